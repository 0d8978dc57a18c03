"""Phase-locked offset-free correction of the end-effector target: what the plan's base model
misses of the gait, learned from the measured error and aimed against.

A trotting base rocks the arm's mount at the gait's period. The base model forecasts most
of it (``base_motion``), and the arm makes up for what it forecasts; what is left is
periodic too: on a standing robot holding a target, about three quarters of the remaining
end-effector error is the same at the same point of every gait cycle. The correction
learns that error per cycle phase and shifts the target the plan aims at by it, ahead of
time, as repetitive control does.

With ``e = p_ee - p*`` the measured error (heading frame: the world frame turned by the
base's yaw) at the clock's phase ``phi`` (``BaseMotion``), each tick updates the table of
``bins`` phase bins by an integral step, spread over the bin and its two neighbours with
weights ``(1/4, 1/2, 1/4)`` (a low-pass over the phase that keeps the learning smooth)::

    c_b += gain w_b e                         (only while |e| < learn_below_m)

and the plan tracks ``p*_k - R_z(r_z) c(phi(t0 + s_k))`` at its nodes, each component
clipped to ``limit_m``. At a fixed point ``e(phi) = 0`` at every phase: the constant part
of the table is an offset-free correction of a steady error, the rest the gait's ripple.
Errors above ``learn_below_m`` (a target that just jumped, a push) are not learned.
"""

from __future__ import annotations

import math

import numpy as np

from lab.control.mpc.base_motion import interp_bins

_SPREAD = ((-1, 0.25), (0, 0.5), (1, 0.25))  # bin offset, weight


class GaitOffset:
    """Phase-indexed end-effector error table and the target offset it gives (module doc)."""

    def __init__(
        self,
        bins: int = 32,
        gain: float = 0.5,
        learn_below_m: float = 0.03,
        limit_m: float = 0.03,
    ) -> None:
        if not 4 <= bins <= 1024:
            raise ValueError(f"bins must be in [4, 1024], got {bins}")
        if not 0.0 < gain <= 1.0:
            raise ValueError(f"gain must be in (0, 1], got {gain}")
        for name, v in (("learn_below_m", learn_below_m), ("limit_m", limit_m)):
            if not 0.0 < v <= 0.5:
                raise ValueError(f"{name} must be in (0, 0.5] m, got {v}")
        self.bins, self.gain = int(bins), float(gain)
        self.learn_below_m, self.limit_m = float(learn_below_m), float(limit_m)
        self.table = np.zeros((self.bins, 3))
        self.updates = 0

    def reset(self) -> None:
        self.table[:] = 0.0
        self.updates = 0

    def _bin(self, phase: float) -> int:
        return int((phase % (2.0 * math.pi)) / (2.0 * math.pi) * self.bins) % self.bins

    def learn(self, phase: float, err_h: np.ndarray) -> bool:
        """Take the measured error ``err_h`` (3,) (m, heading frame) at ``phase`` (rad);
        whether it was learned (finite and below ``learn_below_m``)."""
        e = np.asarray(err_h, dtype=float)
        if not (math.isfinite(phase) and np.all(np.isfinite(e))):
            return False
        if not float(np.linalg.norm(e)) < self.learn_below_m:
            return False
        b = self._bin(phase)
        for db, w in _SPREAD:
            row = self.table[(b + db) % self.bins]
            row += self.gain * w * e
            np.clip(row, -self.limit_m, self.limit_m, out=row)
        self.updates += 1
        return True

    def ahead(self, phases: np.ndarray) -> np.ndarray:
        """``c(phi)`` (M, 3) (heading frame) at the phases (M,), linear between bin
        centres."""
        return interp_bins(self.table, phases)

    def offset_w(self, phases: np.ndarray, yaw: float) -> np.ndarray:
        """The world-frame offset (M, 3) to subtract from the target at the phases (M,),
        turned by the base's ``yaw``."""
        c = self.ahead(phases)
        cy, sy = math.cos(yaw), math.sin(yaw)
        return np.stack([cy * c[:, 0] - sy * c[:, 1], sy * c[:, 0] + cy * c[:, 1], c[:, 2]], 1)
