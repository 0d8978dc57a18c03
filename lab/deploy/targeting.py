"""Setting the deployed robot's end-effector target: the reachable point the IK finds for
it, found again while the base walks, and the target's velocity and preview."""

from __future__ import annotations

from typing import Any

import numpy as np

from lab.deploy.target import reachable

REPROJECT_S = 0.5  # a clamped target's reachable point is found again this often (walking)


class Targeting:
    """The target part of ``lab.deploy.sim.AlmaSim`` (a mixin over its state: the base
    pose, the arm's joints, the IK and the MPC's workspace)."""

    # the state it works on, set by AlmaSim
    time: float
    data: Any
    layout: Any
    stack: Any
    stats: Any
    target_motion: Any
    target_w: np.ndarray
    target_asked_w: np.ndarray
    _projected_t: float

    @property
    def base_can_walk(self) -> bool:  # defined by AlmaSim
        raise NotImplementedError

    def _base_pose6(self) -> np.ndarray:  # defined by AlmaSim
        raise NotImplementedError

    def set_target(self, target_w: np.ndarray) -> float:
        """Set the end-effector target (world); IK moves it to the closest reachable point.
        When the base can walk, "reachable" allows the base to move horizontally: the IK
        runs again with the base shifted by what the arm alone could not reach in x, y, and
        from the MPC's standoff (``lab.control.mpc.station``), so only heights out of the
        arm's band are clamped, and the MPC walks the base there.
        Returns the distance between the asked and the reachable target (m)."""
        p = np.asarray(target_w, dtype=float).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"a target is 3 finite numbers (world x, y, z), got {target_w!r}")
        res = self._reachable(p)
        self.target_asked_w = p
        reachable = np.asarray(res.reachable_w, dtype=float)
        self.target_motion.moved(self.time, self.target_w, reachable)
        self.target_w = reachable
        self.stats.target_distance_m = float(res.distance_m)
        self._projected_t = self.time
        return float(res.distance_m)

    def _reachable(self, p: np.ndarray):
        """The IK's reachable point for ``p`` from the base where it is now (``set_target``)."""
        base6 = self._base_pose6()
        q_arm = self.data.qpos[self.layout.arm_q]
        return reachable(self.stack.ik, self.stack.mpc.workspace, p, base6, q_arm,
                         self.base_can_walk)  # fmt: skip

    def _reproject(self) -> None:
        """While the base may walk, the reachable point of a target that was clamped is
        found again every ``REPROJECT_S`` from where the base has got to (the first one,
        found from where the base was when the target was set, can be a local minimum of
        the IK that the walk no longer needs). Not a move of the target: its velocity
        estimate and preview are left as they are."""
        if not (self.base_can_walk and self.stats.target_distance_m > 0.01):
            return
        if self.time - self._projected_t < REPROJECT_S:
            return
        res = self._reachable(self.target_asked_w)
        self.target_w = np.asarray(res.reachable_w, dtype=float)
        self.stats.target_distance_m = float(res.distance_m)
        self._projected_t = self.time

    @property
    def target_vel_w(self) -> np.ndarray:
        """The target's estimated velocity (world, m/s; ``lab.deploy.target``)."""
        return self.target_motion.vel_w

    def target_preview(self) -> np.ndarray:
        """The target over the MPC's horizon, (K+1, 3) world, carried on at its estimated
        velocity (``lab.deploy.target``); a point (3,) when it stands still."""
        return self.target_motion.preview(self.time, self.target_w, self.stack.mpc.t_grid)
