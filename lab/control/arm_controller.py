"""Computed-torque arm controller for MuJoCo: inverse-dynamics feed-forward on the MPC
plan plus joint PD (paper Sec. III-B: the plan's accelerations and inverse dynamics give
the joint torques).

For the arm joints ``a`` at the current MuJoCo state ``(q, qd)``::

    qdd* = qdd_plan(t) + Kp (q_plan(t) - q) + Kd (qd_plan(t) - qd)
    tau_a = [ M(q) [0_base, 0_legs, qdd*] + h(q, qd) ]_a  =  RNEA(q, qd, [0, 0, qdd*])_a

clipped to the drive limits (+-40 Nm). The RNEA runs on the full floating-base Pinocchio
model (``lab.robot.pinocchio_model``) at the current MuJoCo state, converted with
``lab.robot.conventions``; the base and leg accelerations are taken as zero, as the MPC's
wrench prediction does (with the base welded this is exact). ``h`` holds gravity and the
Coriolis/centrifugal terms, including those from the base's measured velocity. Pinocchio's
``model.armature`` makes ``M`` include the drives' reflected inertia, like MuJoCo's.

The arm's torques depend on the base's acceleration (the legs are other branches of the
tree), but MuJoCo's measured base acceleration (the last step's ``qacc``) is no signal to
feed forward: it cuts the arm's error on a base shaken in free fall, but on the trotting
robot its contact impulses make the arm's tracking worse, not better. What the trot adds
to the gravity load is left to the torque headroom the MPC keeps
(``MpcConfig.torque_margin``).

The plan is interpolated at the current time (``MpcResult.joint_reference``, exact for
its piecewise-constant accelerations). Works for the free-floating model
(``build_mujoco``) and the welded one (``lab.control.ik.build_welded_mujoco``, no free
joint: the base pose is read from the base body and its velocity is zero).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import mujoco
import numpy as np
import pinocchio as pin

from lab.control.base_feedback import BaseFeedback, base_stands
from lab.robot import constants as C
from lab.robot import conventions as cv
from lab.robot.arm import require_arm
from lab.robot.description import RobotDescription
from lab.robot.hand_load import HandLoad
from lab.robot.pinocchio_model import build_pinocchio


class JointPlan(Protocol):
    """What the controller needs from a plan (``lab.control.mpc.MpcResult`` is one)."""

    def joint_reference(self, t_abs: float | np.ndarray) -> tuple[np.ndarray, ...]: ...


@dataclass(frozen=True)
class ComputedTorqueGains:
    """PD gains in acceleration units (the mass matrix scales them): ``kp`` 1/s^2, ``kd``
    1/s. The defaults (``kp = wn^2``, ``kd = 2 wn`` with ``wn = 20 rad/s``) give a
    critically damped error response well inside the 200 Hz physics rate."""

    kp: float = 400.0
    kd: float = 40.0

    def __post_init__(self) -> None:
        if not (self.kp >= 0.0 and self.kd >= 0.0):
            raise ValueError(f"gains must be >= 0, got kp={self.kp}, kd={self.kd}")


class ArmComputedTorque:
    """Computed-torque control of the arm joints of a MuJoCo model of ALMA (module doc)."""

    def __init__(
        self,
        desc: RobotDescription,
        model: mujoco.MjModel,
        gains: ComputedTorqueGains | None = None,
        effort: float = C.ARM_EFFORT_NM,
    ) -> None:
        arm = require_arm(desc, "to control")
        self.desc = desc
        self.gains = gains or ComputedTorqueGains()
        self.effort = float(effort)
        self.pin_model = build_pinocchio(desc)
        self.pin_data = self.pin_model.createData()
        self.layout = cv.JointLayout.of(desc)
        pm = self.pin_model
        names = [pm.names[j] for j in range(2, pm.njoints)]  # revolute joints, model order
        self._mj_qpos = np.array([model.joint(nm).qposadr[0] for nm in names])
        self._mj_dof = np.array([model.joint(nm).dofadr[0] for nm in names])
        arm = arm.joints
        self.arm_qpos = np.array([model.joint(j).qposadr[0] for j in arm])
        self.arm_dof = np.array([model.joint(j).dofadr[0] for j in arm])
        self.arm_ctrl = np.array([model.actuator(j).id for j in arm])
        self._floating = "root" in [model.joint(i).name for i in range(model.njnt)]
        if self._floating:
            root = model.joint("root")
            self._root_qpos = int(root.qposadr[0])
            self._root_dof = int(root.dofadr[0])
        self._base_body = model.body(desc.root.name).id
        self._a = np.zeros(pm.nv)
        self._hand = HandLoad.of(pm)
        self.payload_kg = 0.0
        self.base_feedback: BaseFeedback | None = None
        self.last_correction: tuple[np.ndarray, np.ndarray] | None = None
        self.base_command: np.ndarray | None = None  # the policy's, when not the plan's

    def use_base_feedback(self, on: bool) -> None:
        """Correct the plan's joints for the measured base's deviation from the plan's base
        (``BaseFeedback``; the free-floating model, a plan with a base pose, and a base
        that stands: ``base_stands`` with ``base_command``).
        ``last_correction`` holds the last ``(dq, dqd)`` applied (None: none)."""
        self.last_correction = None
        if not on:
            self.base_feedback = None
        elif self.base_feedback is None:
            L = self.layout
            self.base_feedback = BaseFeedback(build_pinocchio(self.desc), L.arm_q, L.arm_v)

    def set_payload(self, kg: float) -> None:
        """A point mass of ``kg`` at the end-effector in the controller's model (a known
        load in the hand: its weight and inertia enter the feed-forward); 0 removes it."""
        self.payload_kg = self._hand.apply(self.pin_model, kg)

    def pinocchio_state(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Pinocchio ``(q, v)`` of the current MuJoCo state (``conventions`` conversion)."""
        nq_b, nv_b = cv.BASE_NQ, cv.BASE_NV
        q = np.empty(self.pin_model.nq)
        v = np.empty(self.pin_model.nv)
        if self._floating:
            base_qpos = data.qpos[self._root_qpos : self._root_qpos + nq_b]
            base_qvel = data.qvel[self._root_dof : self._root_dof + nv_b]
            q[:nq_b] = cv.qpos_mj_to_pin(base_qpos)
            v[:nv_b] = cv.qvel_mj_to_pin(base_qpos, base_qvel)
        else:  # welded: the base body's pose, at rest
            q[0:3] = data.xpos[self._base_body]
            q[3:7] = cv.quat_wxyz_to_xyzw(data.xquat[self._base_body])
            v[:nv_b] = 0.0
        q[nq_b:] = data.qpos[self._mj_qpos]
        v[nv_b:] = data.qvel[self._mj_dof]
        return q, v

    def torque(
        self,
        data: mujoco.MjData,
        q_ref: np.ndarray,
        qd_ref: np.ndarray,
        qdd_ref: np.ndarray,
    ) -> np.ndarray:
        """(n,) arm torques (Nm) tracking ``(q_ref, qd_ref, qdd_ref)`` (n,) each; a
        non-finite reference gives gravity/bias compensation only."""
        q, v = self.pinocchio_state(data)
        L = self.layout
        e = np.asarray(q_ref, dtype=float) - q[L.arm_q]
        ed = np.asarray(qd_ref, dtype=float) - v[L.arm_v]
        qdd = np.asarray(qdd_ref, dtype=float) + self.gains.kp * e + self.gains.kd * ed
        if not np.all(np.isfinite(qdd)):
            qdd = np.zeros(L.n_arm)
        self._a[:] = 0.0
        self._a[L.arm_v] = qdd
        tau = pin.rnea(self.pin_model, self.pin_data, q, v, self._a)[L.arm_v]
        return np.clip(tau, -self.effort, self.effort)

    def torque_from_plan(self, data: mujoco.MjData, plan: JointPlan, t: float) -> np.ndarray:
        """(n,) torques for the plan interpolated at the absolute time ``t``."""
        q_ref, qd_ref, qdd_ref = plan.joint_reference(float(t))
        self.last_correction = None
        fb = self.base_feedback
        has_base = getattr(plan, "base_pose", None) is not None
        if fb is not None and self._floating and has_base and base_stands(plan, self.base_command):
            pose = data.qpos[self._root_qpos : self._root_qpos + 7]
            vel = data.qvel[self._root_dof : self._root_dof + 6]
            R = np.empty(9)
            mujoco.mju_quat2Mat(R, pose[3:7])
            R = R.reshape(3, 3)  # MuJoCo's free joint: v world frame, w body frame
            dq, dqd = fb.correction(plan, float(t), q_ref, pose[0:3], R, vel[0:3], R @ vel[3:6])
            q_ref, qd_ref = q_ref + dq, qd_ref + dqd
            self.last_correction = (dq, dqd)
        return self.torque(data, q_ref, qd_ref, qdd_ref)

    def apply(self, data: mujoco.MjData, plan: JointPlan, t: float) -> np.ndarray:
        """Write the plan's torques into ``data.ctrl`` (the arm motors) and return them."""
        tau = self.torque_from_plan(data, plan, t)
        data.ctrl[self.arm_ctrl] = tau
        return tau
