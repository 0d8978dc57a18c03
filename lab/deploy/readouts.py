"""What the deployed robot's state reads as: body poses, the base's frame, tilt and twist,
the end-effector and its error, the falls, and the wrenches on the base (the arm's,
measured at its mount, and a push's)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from lab.deploy.pushes import FallWatch, Push
from lab.dynamics.wrench_prediction import MountSensor
from lab.wrench import wrench_world_to_base


@dataclass
class SimStats:
    """The loop's timings, the MPC's last status and the log of events (sim time, kind,
    detail)."""

    mpc_ms: float = 0.0  # the last MPC solve (ms; in the worker thread with mpc_thread)
    mpc_wait_ms: float = 0.0  # the main thread's time in the last MPC tick
    mpc_status: str = ""
    physics_ms: float = 0.0
    policy_ms: float = 0.0
    wrench_ms: float = 0.0
    target_distance_m: float = 0.0
    events: list[tuple[float, str, dict]] = field(default_factory=list)


class Readouts:
    """The read-outs of ``AlmaSim`` (its model, data and the state below)."""

    model: mujoco.MjModel
    data: mujoco.MjData
    base_body: int
    ee_site: int
    target_w: np.ndarray
    time: float
    push: Push | None
    fall_watch: FallWatch
    diverged: bool
    _mount: MountSensor
    _meas_b: np.ndarray
    _meas_step: int
    _physics_steps: int

    def base_twist_heading(self) -> np.ndarray:
        """Measured base velocity (v_x, v_y in the heading frame, w_z world yaw rate)."""
        vel = np.zeros(6)  # (angular, linear), world frame, at the base origin
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_BODY,
                                 self.base_body, vel, 0)  # fmt: skip
        R = self.data.xmat[self.base_body].reshape(3, 3)
        yaw = math.atan2(R[1, 0], R[0, 0])
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([c * vel[3] + s * vel[4], -s * vel[3] + c * vel[4], vel[2]])

    @property
    def wrench_meas_b(self) -> np.ndarray:
        """(6,) the arm's wrench on the base measured at its mount after the last physics
        step (``MountSensor``; base frame, about the base origin), computed when
        first read after each step: the policy ticks inside ``step(n)`` read it fresh, and
        steps nobody reads cost nothing. Zeros before the first step after a (re)build;
        after a divergence, the last finite value."""
        if self._meas_step != self._physics_steps and not self.diverged:
            self._meas_b = self._mount.wrench(self.data)
            self._meas_step = self._physics_steps
        return self._meas_b

    def body_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """World positions (nbody, 3) and quaternions (nbody, 4) (w, x, y, z)."""
        return self.data.xpos.copy(), self.data.xquat.copy()

    @property
    def falls(self) -> list[float]:
        """Sim times of the falls since the last reset (or respawn)."""
        return self.fall_watch.falls

    @property
    def fallen(self) -> bool:
        """Down since the last counted fall (see ``falls``) and not up again."""
        return self.fall_watch.down

    @property
    def tilt_deg(self) -> float:
        """Angle between the base z axis and the world z axis (degrees)."""
        up_z = float(self.data.xmat[self.base_body][8])
        return math.degrees(math.acos(max(-1.0, min(1.0, up_z))))

    @property
    def ee_w(self) -> np.ndarray:
        return self.data.site_xpos[self.ee_site].copy()

    @property
    def ee_error_m(self) -> float:
        """|p_ee - p_target| (m): the end-effector's distance from the reachable target."""
        return float(np.linalg.norm(self.data.site_xpos[self.ee_site] - self.target_w))

    def base_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """Base origin (3,) and R_world_base (3, 3)."""
        return self.data.xpos[self.base_body].copy(), self.data.xmat[self.base_body].reshape(
            3, 3
        ).copy()

    def push_force_world(self) -> np.ndarray:
        return np.zeros(3) if self.push is None else self.push.force_at(self.time)

    def external_wrench_b(self) -> np.ndarray:
        _, R = self.base_frame()
        return wrench_world_to_base(
            R[None], np.concatenate([self.push_force_world(), np.zeros(3)])[None]
        )[0]
