"""Wrench sequence generator of paper Sec. III-C (eq. 4-6) and wrench frame helpers.

Pure numpy, vectorised over N environments; importing ``lab.wrench`` pulls in nothing but
numpy (MuJoCo is only used by the tests).

Modules:
    config     ``WrenchGeneratorConfig``, the horizons and the quadratic's knots
    generator  ``WrenchSequenceGenerator``: the observed
               quadratic wrench (eq. 4-5, zero-mean reading of eq. 5), its predictions at
               the policy's horizons (eq. 6) and the unobserved acceleration disturbance
    frames     rotating wrenches world <-> base and shifting them to the COM for
               MuJoCo's ``xfrc_applied``
    ranges     default ``w_min``/``w_max``/``beta`` ranges (placeholders until derived from
               the arm configurations)
"""

from lab.wrench.config import (
    HORIZONS_S,
    KNOT_TIMES,
    N_HORIZONS,
    WINDOW_S,
    WRENCH_DIM_NAMES,
    WrenchGeneratorConfig,
    lagrange_basis,
)
from lab.wrench.frames import (
    rotate_wrench,
    wrench_base_to_world,
    wrench_to_com,
    wrench_world_to_base,
)
from lab.wrench.generator import WrenchSequenceGenerator, sample_in_ball
from lab.wrench.ranges import DEFAULT_BETA_RANGE, DEFAULT_W_MAX, DEFAULT_W_MIN

__all__ = [
    "DEFAULT_BETA_RANGE",
    "DEFAULT_W_MAX",
    "DEFAULT_W_MIN",
    "HORIZONS_S",
    "KNOT_TIMES",
    "N_HORIZONS",
    "WINDOW_S",
    "WRENCH_DIM_NAMES",
    "WrenchGeneratorConfig",
    "WrenchSequenceGenerator",
    "lagrange_basis",
    "rotate_wrench",
    "sample_in_ball",
    "wrench_base_to_world",
    "wrench_to_com",
    "wrench_world_to_base",
]
