"""The wrench generator's configuration, its time grid and the quadratic's basis.

The observed wrench is a quadratic in Lagrange form through knots at ``KNOT_TIMES`` over a
``WINDOW_S`` window; the policy observes it at ``HORIZONS_S``. Every module that needs the
horizons takes them from here.

Our reading of eq. 5. The paper writes ``w_{t+2+dt} ~ U(w_{t+2} - beta w_min,
w_{t+2} + beta w_max)``. Taken literally this is not a sensible increment: with
``w_min < 0`` (every force/torque range here straddles 0) the lower end
``w - beta w_min`` lies ABOVE ``w``. With beta = 0.15, ``Fx in [-60, 60]`` gives the
single point ``[w + 9, w + 9]`` and ``Fz in [-150, 30]`` the reversed interval
``[w + 22.5, w + 4.5]`` (numpy's ``uniform`` samples it silently): every increment is
positive and the knot runs into ``w_max``. A reading with ``|w_min|`` as the lower scale,
``U(w - beta |w_min|, w + beta w_max)``, still has the mean increment
``beta (w_max + w_min) / 2``, non-zero for any asymmetric range, and random-walks the last
knot into a bound, where the clip holds it: an independent re-implementation saw Fz
stuck at -60 N in 95 % of envs after 19 s. We keep what the paper evidently intends, an
increment whose size scales with beta and with the range, but make it zero-mean and symmetric:
``u ~ U(-beta h, +beta h)``. The clipped last knot then performs a symmetric bounded
random walk whose long-run distribution spans ``[w_min, w_max]`` (tested).

"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lab.wrench.ranges import (
    DEFAULT_BETA_RANGE,
    DEFAULT_FORCE_COEFF_RADIUS,
    DEFAULT_FORCE_NOISE_STD,
    DEFAULT_TORQUE_COEFF_RADIUS,
    DEFAULT_TORQUE_NOISE_STD,
    DEFAULT_W_MAX,
    DEFAULT_W_MIN,
)

__all__ = [
    "HORIZONS_S",
    "KNOT_TIMES",
    "N_HORIZONS",
    "WINDOW_S",
    "WRENCH_DIM_NAMES",
    "WrenchGeneratorConfig",
    "lagrange_basis",
]

#: Relative times (s) of the three knots of the quadratic (eq. 4).
KNOT_TIMES: tuple[float, float, float] = (0.0, 1.0, 2.0)
#: Length (s) of the window the quadratic describes; horizons must lie in [0, WINDOW_S].
WINDOW_S: float = 2.0
#: Relative times (s) at which the policy observes the wrench sequence (eq. 6): the one
#: definition of the horizons, used by the generator, the wrench prediction, the
#: observation and the app.
HORIZONS_S: tuple[float, ...] = (0.0, 0.2, 0.4, 0.6, 0.8)
#: Number of horizons, ``len(HORIZONS_S)``.
N_HORIZONS: int = len(HORIZONS_S)
#: Names of the six wrench dimensions, in order.
WRENCH_DIM_NAMES: tuple[str, ...] = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")


def lagrange_basis(s: ArrayLike) -> NDArray[np.float64]:
    """Lagrange basis of the knots at ``s = 0, 1, 2``: ``q(s) = l(s) @ k``.

    ``l0 = (s-1)(s-2)/2``, ``l1 = -s(s-2)``, ``l2 = s(s-1)/2``; ``l_i(j) = [i == j]`` and
    ``l0 + l1 + l2 = 1`` for every ``s``. ``s`` holds relative times (s) of any shape
    ``(*S)``; returns the basis, ``(*S, 3)``.
    """
    s_arr = np.asarray(s, dtype=np.float64)
    return np.stack(
        [0.5 * (s_arr - 1.0) * (s_arr - 2.0), -s_arr * (s_arr - 2.0), 0.5 * s_arr * (s_arr - 1.0)],
        axis=-1,
    )


def _vec6(value: Any, name: str) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"{name} must be 6 numbers [Fx, Fy, Fz, Tx, Ty, Tz]; got {value!r}"
        ) from exc
    if arr.shape != (6,):
        raise ValueError(
            f"{name} must be a 6-vector [Fx, Fy, Fz, Tx, Ty, Tz] (N, Nm, world frame); "
            f"got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite; got {arr.tolist()}")
    return tuple(float(x) for x in arr)


def _nonneg(value: Any, name: str, unit: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a finite number >= 0 ({unit}); got {value!r}") from exc
    if not math.isfinite(x) or x < 0.0:
        raise ValueError(f"{name} must be a finite number >= 0 ({unit}); got {value!r}")
    return x


@dataclasses.dataclass(frozen=True)
class WrenchGeneratorConfig:
    """Configuration of :class:`WrenchSequenceGenerator` (paper Sec. III-C).

    Vectors are normalised to tuples of floats and validated on construction; use
    ``dataclasses.replace(cfg, field=...)`` for variants (it validates again).

    ``w_min`` and ``w_max`` (6,) are the lower and upper bounds ``[Fx, Fy, Fz, Tx, Ty, Tz]``
    (world frame, N / Nm, eq. 4), with ``w_min < w_max`` in every dimension. ``beta_range``
    is ``(beta_lo, beta_hi)`` with ``0 <= beta_lo <= beta_hi <= 1``: per episode
    ``beta ~ U(beta_lo, beta_hi)``, and the last knot moves by at most
    ``beta (w_max - w_min) / 2`` per step (eq. 5, zero-mean reading). ``horizons`` are the
    relative times (s) of the predictions fed to the policy (eq. 6): at least one, each in
    [0, 2] (the window of the quadratic).
    """

    w_min: tuple[float, ...] = DEFAULT_W_MIN
    w_max: tuple[float, ...] = DEFAULT_W_MAX
    beta_range: tuple[float, float] = DEFAULT_BETA_RANGE
    dt: float = 0.02  # s, in (0, 1): step of the sliding window (paper: 0.02 s, 50 Hz policy)
    horizons: tuple[float, ...] = HORIZONS_S
    force_coeff_radius: float = DEFAULT_FORCE_COEFF_RADIUS  # kg, radius of the v_force ball
    torque_coeff_radius: float = DEFAULT_TORQUE_COEFF_RADIUS  # kg m^2, radius of the v_torque ball
    force_noise_std: float = DEFAULT_FORCE_NOISE_STD  # N: Gaussian noise std, unobserved force
    torque_noise_std: float = DEFAULT_TORQUE_NOISE_STD  # Nm: Gaussian noise std, unobserved torque
    observed_enabled: bool = True  # False: the observed wrench and its predictions are zero
    unobserved_enabled: bool = True  # False: the unobserved disturbance is zero

    def __post_init__(self) -> None:
        def put(name: str, value: Any) -> None:
            object.__setattr__(self, name, value)

        w_min = _vec6(self.w_min, "w_min")
        w_max = _vec6(self.w_max, "w_max")
        bad = [
            f"{WRENCH_DIM_NAMES[i]} (w_min={w_min[i]:g}, w_max={w_max[i]:g})"
            for i in range(6)
            if not w_min[i] < w_max[i]
        ]
        if bad:
            raise ValueError(
                "w_min must be strictly below w_max in every dimension; violated in "
                + ", ".join(bad)
            )
        put("w_min", w_min)
        put("w_max", w_max)

        try:
            beta = tuple(float(b) for b in self.beta_range)
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"beta_range must be a pair (beta_lo, beta_hi); got {self.beta_range!r}"
            ) from exc
        if len(beta) != 2 or not (0.0 <= beta[0] <= beta[1] <= 1.0):
            raise ValueError(
                "beta_range must be a pair (beta_lo, beta_hi) with "
                f"0 <= beta_lo <= beta_hi <= 1; got {self.beta_range!r}"
            )
        put("beta_range", beta)

        try:
            dt = float(self.dt)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"dt must be a number in (0, 1) s; got {self.dt!r}") from exc
        if not (0.0 < dt < 1.0):
            raise ValueError(
                f"dt must be in (0, 1) s (the window slides by dt, knots sit 1 s apart); "
                f"got {self.dt!r}"
            )
        put("dt", dt)

        try:
            horizons = tuple(float(h) for h in np.asarray(self.horizons, dtype=np.float64).ravel())
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"horizons must be a sequence of times in [0, {WINDOW_S:g}] s; "
                f"got {self.horizons!r}"
            ) from exc
        if not horizons or not all(0.0 <= h <= WINDOW_S for h in horizons):
            raise ValueError(
                f"horizons must be a non-empty sequence of times in [0, {WINDOW_S:g}] s "
                f"(the quadratic's window); got {self.horizons!r}"
            )
        put("horizons", horizons)

        put("force_coeff_radius", _nonneg(self.force_coeff_radius, "force_coeff_radius", "kg"))
        put(
            "torque_coeff_radius",
            _nonneg(self.torque_coeff_radius, "torque_coeff_radius", "kg m^2"),
        )
        put("force_noise_std", _nonneg(self.force_noise_std, "force_noise_std", "N"))
        put("torque_noise_std", _nonneg(self.torque_noise_std, "torque_noise_std", "Nm"))

        for name in ("observed_enabled", "unobserved_enabled"):
            value = getattr(self, name)
            if not isinstance(value, bool | np.bool_):
                raise ValueError(f"{name} must be True or False; got {value!r}")
            put(name, bool(value))

    @property
    def half_range(self) -> NDArray[np.float64]:
        """(6,) ``h = (w_max - w_min) / 2``, the scale of the eq. 5 increment."""
        return 0.5 * (np.asarray(self.w_max) - np.asarray(self.w_min))
