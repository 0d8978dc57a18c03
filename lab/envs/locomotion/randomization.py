"""Per-episode randomisation of each simulation's model: foot friction, a payload on the
base (its mass and a COM offset), extra base inertia and the legs' motor strength.

At every reset of a robot the draws are, in this order: friction ``U(friction)``,
payload mass ``U(payload_kg)``, COM offset ``U(-com_offset, com_offset)^3``, motor strength
``U(motor_strength)`` and, only when some ``base_inertia_add`` is positive, the added
principal inertia ``U(0, 1)^3 * base_inertia_add``. The payload adds to the base's mass,
the COM offset to its COM, the added inertia (principal axes of the base's inertial frame,
mapped onto the base axes) to its diagonal inertia; the motor strength scales the leg
actuators' kp and kd. With randomisation off, nothing is drawn and the nominal model runs.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np

from lab.arrays import copy, draw_uniform, like, namespace, zeros
from lab.envs.locomotion.config import RandomizationConfig
from lab.envs.locomotion.state import ModelIndex


class ModelRandomization:
    """The randomised model fields of N simulations and the draws that set them
    (module docstring); ``friction`` (N,), ``payload`` (N, 4: mass, COM offset) and
    ``motor_strength`` (N,) are what the privileged observation reads."""

    def __init__(self, cfg: RandomizationConfig, model: mujoco.MjModel, idx: ModelIndex,
                 expand: Callable[[str], Any], ref: Any, n: int) -> None:  # fmt: skip
        self.cfg, self.idx, self.ref = cfg, idx, ref
        self._friction = expand("geom_friction")
        self._mass = expand("body_mass")
        # (N, nbody, 3): each body's COM in its frame, the base's as randomised
        self.ipos = expand("body_ipos")
        self.inertia = expand("body_inertia")
        self._gain = expand("actuator_gainprm")
        self._bias = expand("actuator_biasprm")
        b = idx.base_body
        self._mass0 = float(model.body_mass[b])
        self._ipos0 = copy(like(ref, model.body_ipos[b]))
        self._inertia0 = copy(like(ref, model.body_inertia[b]))
        # base-frame axis j's share of principal axis i: the squared entries of the
        # rotation from the inertial (principal) frame to the base frame
        R_ib = np.zeros(9)
        mujoco.mju_quat2Mat(R_ib, model.body_iquat[b])
        self._inertia_share = like(ref, R_ib.reshape(3, 3).T ** 2)
        a0 = idx.leg_actuators[0]
        self._kp, self._kd = model.actuator_gainprm[a0, 0], -model.actuator_biasprm[a0, 2]
        self.friction = zeros(ref, (n,)) + 1.0
        self.payload = zeros(ref, (n, 4))
        self.motor_strength = zeros(ref, (n,)) + 1.0

    def reset(self, ids: Any, rng: Any) -> None:
        """Draw and set the fields of the robots ``ids`` (module docstring)."""
        rz, ref, n = self.cfg, self.ref, int(ids.shape[0])
        xp = namespace(ref)
        if rz.enabled:
            fr = draw_uniform(rng, *rz.friction, (n,), ref)
            pm = draw_uniform(rng, *rz.payload_kg, (n,), ref)
            com = draw_uniform(rng, -rz.com_offset, rz.com_offset, (n, 3), ref)
            ms = draw_uniform(rng, *rz.motor_strength, (n,), ref)
            added = zeros(ref, (n, 3))
            if any(x > 0.0 for x in rz.base_inertia_add):  # no draw: the streams stay as before
                added = draw_uniform(rng, 0.0, 1.0, (n, 3), ref) * like(ref, rz.base_inertia_add)
        else:
            fr, pm, com = zeros(ref, (n,)) + 1.0, zeros(ref, (n,)), zeros(ref, (n, 3))
            ms, added = zeros(ref, (n,)) + 1.0, zeros(ref, (n, 3))
        self.friction[ids], self.motor_strength[ids] = fr, ms
        self.payload[ids] = xp.concatenate([pm[:, None], com], axis=-1)
        for g in self.idx.foot_geoms:
            self._friction[ids, g, 0] = fr
        b = self.idx.base_body
        self._mass[ids, b] = self._mass0 + pm
        self.ipos[ids, b] = self._ipos0 + com
        self.inertia[ids, b] = self._inertia0 + added @ self._inertia_share.T
        for a in self.idx.leg_actuators:
            self._gain[ids, a, 0] = self._kp * ms
            self._bias[ids, a, 1] = -self._kp * ms
            self._bias[ids, a, 2] = -self._kd * ms
