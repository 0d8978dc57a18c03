"""Base-motion feedback for the arm's joint reference: the arm makes up, at the physics rate,
for the difference between the base pose a plan expected and the one measured.

A plan gives the joints ``q_p(t)`` for a base that follows the plan's base model
``(p_p(t), R_p(t))``; the end-effector it means is ``x_p = p_p + R_p r(q_p)`` with ``r`` the
end-effector in the base frame. On the measured base ``(p_m, R_m)`` the same joints put it
at ``p_m + R_m r(q_p)``, off by::

    e = (p_p - p_m) + (R_p - R_m) r(q_p)                                  (world)
    de/dt = (v_p + w_p x R_p r) - (v_m + w_m x R_m r)

(the base twists ``(v, w)`` in the world frame; the plan's from its base pose sampled
``DT_S`` apart, the measured one from MuJoCo). One damped least-squares step of the arm's
base-frame position Jacobian ``J_b`` at ``q_p`` turns it into the joints' correction::

    dq  = J_b^T (J_b J_b^T + lambda^2 I)^-1 R_m^T e
    dqd = g J_b^T (J_b J_b^T + lambda^2 I)^-1 R_m^T de/dt

added to the plan's ``(q_p, qd_p)`` (``qdd_p`` is kept), each clipped per joint to
``max_rad`` and ``max_rad_s``, so a plan whose base model is far off (a fall, a reset) does
not throw the arm. The MPC replans from the measured base at 100 Hz, so the position term
is the base model's error over one tick, small; the velocity term matters: the base model
forecasts the base's pose but not its measured velocity, and a trotting base's feet hit
the ground in sharp events the forecast misses. The velocity gain ``g`` < 1 keeps the
correction off the base's measurement noise (at ``g = 1`` the steps settle slower).

It acts only while the base stands (``base_stands``): held at a station-keeping anchor,
or with the plan's base command, and the command the policy is given when that is not
the plan's (a manual one), within ``STILL_COMMAND``. On a walking base the plan's base
model is the command's first-order lag (a pinned plan's base does not move at all), and
a trot at 0.4-0.5 m/s sideways leaves it tenths of a m/s off the measured velocity: the
correction then sits at its clip and throws the heavy arm about while the robot strafes,
which on rough ground ended in falls.

The next plan is seeded with the arm's state less the last correction (``AlmaSim``): on
the base model's motion, that state gives the end-effector velocity measured, so the plan
starts where the arm really is; seeded with the corrected velocity, the plan would work
against the correction, and ``g`` above about 0.4 shakes the robot.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from lab.robot.spatial import rpy_to_matrix

DT_S = 0.005  # s, the step over which the plan's base twist is differenced
STILL_COMMAND = 0.05  # m/s and rad/s: a plan whose base command stays within stands


def base_stands(plan, command: np.ndarray | None = None) -> bool:
    """Whether the base stands under ``plan``: the policy's ``command`` (3,) (given when it
    is not the plan's, e.g. a manual one; None: the plan's) within ``STILL_COMMAND``, and
    the plan's base held at an anchor or commanded within ``STILL_COMMAND`` at every node
    (a plan without a base command: True)."""
    if command is not None and float(np.abs(command).max()) > STILL_COMMAND:
        return False
    if getattr(plan, "anchor", None) is not None:
        return True
    cmd = getattr(plan, "base_cmd_plan", None)
    return cmd is None or float(np.abs(cmd).max(initial=0.0)) <= STILL_COMMAND


def _plan_base(plan, t_abs: float) -> np.ndarray:
    """The plan's base pose (6,) ``[p, roll, pitch, yaw]`` at ``t_abs``, linear between
    nodes (clamped to the horizon)."""
    s = min(max(t_abs - plan.t0, 0.0), float(plan.t[-1]))
    return np.array([np.interp(s, plan.t, plan.base_pose[:, i]) for i in range(6)])


def _omega(R0: np.ndarray, R1: np.ndarray, dt: float) -> np.ndarray:
    """World angular velocity (3,) taking ``R0`` to ``R1`` over ``dt``."""
    return pin.log3(R1 @ R0.T) / dt


class BaseFeedback:
    """Joint-reference correction for the measured base's deviation (module docstring)."""

    def __init__(
        self,
        model: pin.Model,
        arm_q: slice | np.ndarray,
        arm_v: slice | np.ndarray,
        velocity_gain: float = 0.6,
        damping_m: float = 0.01,
        max_rad: float = 0.15,
        max_rad_s: float = 1.0,
    ) -> None:
        if not 0.0 <= velocity_gain <= 1.0:
            raise ValueError(f"velocity_gain must be in [0, 1], got {velocity_gain}")
        if not damping_m > 0.0:
            raise ValueError(f"damping_m must be > 0, got {damping_m}")
        if not (max_rad > 0.0 and max_rad_s > 0.0):
            raise ValueError(f"max_rad and max_rad_s must be > 0, got {max_rad}, {max_rad_s}")
        self.model, self.data = model, model.createData()
        self.arm_q, self.arm_v = arm_q, arm_v
        self.velocity_gain, self.damping = float(velocity_gain), float(damping_m)
        self.max_rad, self.max_rad_s = float(max_rad), float(max_rad_s)
        self.frame = model.getFrameId("ee")
        self.q = pin.neutral(model)  # base at the origin: frame placements are base-frame

    def ee_base(self, q_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The end-effector (3,) in the base frame and its position Jacobian (3, n) in the
        arm joints, at ``q_arm``."""
        m, d = self.model, self.data
        self.q[self.arm_q] = q_arm
        pin.computeJointJacobians(m, d, self.q)
        pin.updateFramePlacements(m, d)
        J = pin.getFrameJacobian(m, d, self.frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        return d.oMf[self.frame].translation.copy(), J[0:3, self.arm_v]

    def correction(
        self,
        plan,
        t_abs: float,
        q_ref: np.ndarray,
        base_p: np.ndarray,
        base_R: np.ndarray,
        base_v: np.ndarray,
        base_w: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(dq, dqd)`` (n,) each for the plan's joints ``q_ref`` at ``t_abs`` on the
        measured base ``(p, R, v, w)`` (world frame)."""
        b0, b1 = _plan_base(plan, t_abs), _plan_base(plan, t_abs + DT_S)
        R_p, R_p1 = rpy_to_matrix(b0[3:6]), rpy_to_matrix(b1[3:6])
        r, J = self.ee_base(q_ref)
        e = (b0[0:3] - base_p) + (R_p - base_R) @ r
        v_p, w_p = (b1[0:3] - b0[0:3]) / DT_S, _omega(R_p, R_p1, DT_S)
        de = (v_p + np.cross(w_p, R_p @ r)) - (base_v + np.cross(base_w, base_R @ r))
        A = J @ J.T + self.damping**2 * np.eye(3)
        Jp = J.T @ np.linalg.inv(A)
        dq = np.clip(Jp @ (base_R.T @ e), -self.max_rad, self.max_rad)
        dqd = np.clip(self.velocity_gain * (Jp @ (base_R.T @ de)), -self.max_rad_s, self.max_rad_s)
        return dq, dqd
