"""The end-effector target's motion: its velocity, estimated from the targets set, and its
preview over the MPC's horizon.

The velocity is the target's move since the last earlier instant it was set, low-pass
filtered with time constant ``TARGET_VEL_TAU_S``; a move faster than ``TARGET_JUMP_M_S``
was set, not dragged (the velocity is zero), and a target not set for ``TARGET_STILL_S``
stands still. The preview carries the target on at that velocity, damped::

    p(t + s) = p + v tau (1 - exp(-s / tau)),    tau = PREVIEW_TAU_S
"""

from __future__ import annotations

import math

import numpy as np

from lab.control.mpc.station import standoff

TARGET_VEL_TAU_S = 0.1
PREVIEW_TAU_S = 0.3
TARGET_JUMP_M_S = 3.0
TARGET_STILL_S = 0.15


class TargetMotion:
    """The target's estimated velocity and preview (module docstring)."""

    def __init__(self) -> None:
        self.vel_w = np.zeros(3)  # the target's estimated velocity (world, m/s)
        self.set_t: float | None = None  # when a target was last set (sim time, s)
        self._ref: tuple[float, np.ndarray, np.ndarray] | None = None

    def moved(self, t: float, old_w: np.ndarray, new_w: np.ndarray) -> None:
        """The target in force, ``old_w``, is set to ``new_w`` at time ``t``. Several
        targets set at one time count as one move, the last one's: the velocity comes from
        the target and velocity in force at the last earlier instant."""
        if self.set_t is None or t - self.set_t > TARGET_STILL_S:
            self.vel_w = np.zeros(3)
            self._ref = None
        else:
            if t - self.set_t > 1e-9 or self._ref is None:  # a new instant
                self._ref = (self.set_t, np.array(old_w, dtype=float), self.vel_w.copy())
            t_ref, p_ref, v_ref = self._ref
            dt = t - t_ref
            if dt > 1e-9:
                v = (np.asarray(new_w, dtype=float) - p_ref) / dt
                if float(np.linalg.norm(v)) > TARGET_JUMP_M_S:  # set, not dragged: at rest
                    self.vel_w = np.zeros(3)
                else:
                    a = 1.0 - math.exp(-dt / TARGET_VEL_TAU_S)
                    self.vel_w = v_ref + a * (v - v_ref)
        self.set_t = t

    def preview(self, t: float, target_w: np.ndarray, t_grid: np.ndarray) -> np.ndarray:
        """The target over the offsets ``t_grid`` (K+1,) from ``t``: (K+1, 3) world, or the
        point (3,) itself when it stands still."""
        still = self.set_t is None or t - self.set_t > TARGET_STILL_S
        if still or not np.any(self.vel_w):
            return np.array(target_w, dtype=float)
        reach = PREVIEW_TAU_S * (1.0 - np.exp(-np.asarray(t_grid)[:, None] / PREVIEW_TAU_S))
        return target_w + reach * self.vel_w


def reachable(ik, workspace, p: np.ndarray, base6: np.ndarray, q_arm: np.ndarray,
              may_walk: bool):  # fmt: skip
    """The IK's reachable point for the target ``p`` (``lab.control.ik.IkResult``) from the
    base pose ``base6`` (6,), the arm at ``q_arm``. When the base may walk and the arm
    alone falls more than 1 cm short, the IK runs again from the base shifted by what the
    arm could not reach in x, y, and from the MPC's standoff
    (``lab.control.mpc.station.standoff``), and the closest of the three counts: only
    heights out of the arm's band stay clamped, and the MPC walks the base there."""
    res = ik.solve(p, base6, q_init=q_arm)
    if not (may_walk and res.distance_m > 0.01):
        return res
    moved = base6.copy()
    moved[0:2] += p[0:2] - np.asarray(res.reachable_w, dtype=float)[0:2]
    bases = [moved]
    goal = standoff(workspace, base6, p)
    if goal is not None:  # where the MPC would walk the base to
        bases.append(np.array([goal[0], goal[1], *base6[2:6]]))
    for base in bases:
        far = ik.solve(p, base, q_init=q_arm)
        if far.distance_m < res.distance_m:
            res = far
    return res
