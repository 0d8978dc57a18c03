"""The wrench the arm exerts on ALMA's base: predicted from the MPC plan, and measured in
MuJoCo (paper Sec. III-B: "the planned state-input trajectory is used to calculate ... the
wrench sequence exerted on the base using an inverse dynamic formulation").

Prediction (Pinocchio RNEA, base fixed at its current pose, base velocity and
acceleration ignored as in the paper): for joint positions, velocities and accelerations
``(q, qd, qdd)`` of the arm, ``pin.rnea`` fills ``data.f[j]``, the spatial force that the
parent of joint ``j`` exerts on the subtree of ``j`` (frame of joint ``j``, about its
origin). For the first arm joint ``j`` (SH_ROT), whose parent is the base,

    w_arm_on_base = -liMi[j] . f[j]          (base frame, about the base origin)

is the reaction on the trunk. The arm's base link is rigidly part of the trunk, so no arm
joint carries its weight; we add it explicitly::

    w_link = [m_l g_b, c_l x (m_l g_b)],      g_b = R_world_base^T (0, 0, -9.81)

with ``c_l`` the link's COM in the base frame. Gravity enters the RNEA rotated into the
base frame (the base sits at the origin of the model, identity orientation), which is the
same as placing the base at its current orientation.

Layout: ``[Fx, Fy, Fz, Tx, Ty, Tz]`` (N, Nm) in the base frame about the base origin (the
trunk's geometric centre, where the training wrench generator applies its wrench); the
sequence at ``t + HORIZON_OFFSETS_S`` is (5, 6), exactly one env's row of the policy's
``TermInputs.wrench_pred_b`` (N, 5, 6). A hanging arm pulls the base down: ``Fz < 0``.

Measurement (MuJoCo): the force/torque sensors ``arm_mount_force``/``arm_mount_torque`` at
site ``arm_mount_sensor`` (SH_ROT origin, in the arm's shoulder body) report the wrench the
parent (trunk) exerts on the arm, in the site frame, about the site; the arm's wrench on
the trunk is minus that, rotated into the base frame and moved to the base origin
(``T_o = T_s + p_s x F``), plus the base link's weight. ``mount_wrench_mujoco`` does this;
tests compare it with the prediction.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import mujoco
import numpy as np
import pinocchio as pin

from lab.robot.arm import require_arm
from lab.robot.conventions import JointLayout
from lab.robot.description import RobotDescription
from lab.robot.hand_load import HandLoad
from lab.robot.mujoco_model import MOUNT_SENSOR_SITE
from lab.robot.pinocchio_model import build_pinocchio
from lab.robot.spatial import cross
from lab.wrench.config import HORIZONS_S

HORIZON_OFFSETS_S = HORIZONS_S  # paper Sec. III-C / eq. 6 (``lab.wrench.HORIZONS_S``)
GRAVITY = 9.81


class JointPlan(Protocol):
    """What the predictor needs from a plan (``lab.control.mpc.MpcResult`` is one)."""

    def joint_reference(self, t_abs: float | np.ndarray) -> tuple[np.ndarray, ...]: ...


def _require_arm(desc: RobotDescription):
    return require_arm(desc, "and exerts no arm wrench")


def base_link_wrench(desc: RobotDescription, R_world_base: np.ndarray) -> np.ndarray:
    """(6,) weight of the arm's base link on the trunk: base frame, about the base origin."""
    arm = _require_arm(desc)
    link = arm.base_link_inertial
    g_b = np.asarray(R_world_base, dtype=float).T @ np.array([0.0, 0.0, -GRAVITY])
    f = link.mass * g_b
    return np.concatenate([f, cross(link.com, f)])


class WrenchPredictor:
    """Arm-on-base wrench by Pinocchio RNEA for one arm configuration (module docstring)."""

    def __init__(self, desc: RobotDescription, model: pin.Model | None = None) -> None:
        arm = _require_arm(desc)
        self.desc = desc
        # A private model: we change its gravity vector per call.
        self.model = build_pinocchio(desc) if model is None else pin.Model(model)
        self.data = self.model.createData()
        self.layout = JointLayout.of(desc)
        self.n = self.layout.n_arm
        self.joint_id = self.model.getJointId(arm.joints[0])
        if self.model.parents[self.joint_id] != 1:
            raise RuntimeError(f"{arm.joints[0]} is not attached to the base joint")
        self._q = pin.neutral(self.model)  # base at the origin, identity orientation
        self._v = np.zeros(self.model.nv)
        self._a = np.zeros(self.model.nv)
        link = arm.base_link_inertial
        self._link_mass, self._link_com = link.mass, np.asarray(link.com, dtype=float)
        self._hand = HandLoad.of(self.model)
        self.payload_kg = 0.0

    def set_payload(self, kg: float) -> None:
        """A point mass of ``kg`` at the end-effector in the prediction's arm model (a
        known load in the hand: its weight and inertia enter the predicted wrench); 0
        removes it."""
        self.payload_kg = self._hand.apply(self.model, kg)

    def wrench(
        self, R_world_base: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray
    ) -> np.ndarray:
        """(6,) ``[F, T]`` the arm (incl. its base link) exerts on the base, base frame,
        about the base origin, for arm joint positions/velocities/accelerations (n,)."""
        R = np.asarray(R_world_base, dtype=float).reshape(3, 3)
        g_b = R.T @ np.array([0.0, 0.0, -GRAVITY])
        self.model.gravity = pin.Motion(g_b, np.zeros(3))
        L = self.layout
        self._q[L.arm_q] = q
        self._v[L.arm_v] = qd
        self._a[L.arm_v] = qdd
        pin.rnea(self.model, self.data, self._q, self._v, self._a)
        f = self.data.liMi[self.joint_id].act(self.data.f[self.joint_id])
        f_link = self._link_mass * g_b
        out = np.empty(6)
        out[0:3] = -np.asarray(f.linear) + f_link
        out[3:6] = -np.asarray(f.angular) + cross(self._link_com, f_link)
        return out

    def wrench_batch(
        self, R_world_base: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray
    ) -> np.ndarray:
        """(M, 6) wrenches for M joint states (M, n) under one base orientation."""
        q, qd, qdd = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (q, qd, qdd))
        return np.stack([self.wrench(R_world_base, *s) for s in zip(q, qd, qdd, strict=True)])

    def predict(
        self,
        plan: JointPlan,
        R_world_base: np.ndarray,
        t: float,
        offsets_s: Sequence[float] = HORIZON_OFFSETS_S,
    ) -> np.ndarray:
        """(len(offsets), 6) predicted wrench at ``t + offsets`` from the plan (interpolated
        on its time grid), base fixed at its current orientation ``R_world_base``: one
        env's row of the policy's ``wrench_pred_b``. Non-finite results become zeros."""
        ts = float(t) + np.asarray(offsets_s, dtype=float)
        q, qd, qdd = plan.joint_reference(ts)
        out = self.wrench_batch(R_world_base, q, qd, qdd)
        return np.where(np.isfinite(out), out, 0.0)


class MountSensor:
    """The arm's wrench on the trunk measured by MuJoCo's mount force/torque sensors of
    ``model`` (valid after ``mj_forward``/``mj_step``), base frame about the base origin,
    plus the arm base link's weight, in the layout of ``WrenchPredictor.wrench``. The
    body, site and sensor addresses are looked up once."""

    def __init__(self, desc: RobotDescription, model: mujoco.MjModel) -> None:
        arm = _require_arm(desc)
        self.base = model.body(desc.root.name).id
        self.site = model.site(MOUNT_SENSOR_SITE).id
        force, torque = model.sensor("arm_mount_force"), model.sensor("arm_mount_torque")
        self._f = slice(int(force.adr[0]), int(force.adr[0]) + 3)
        self._t = slice(int(torque.adr[0]), int(torque.adr[0]) + 3)
        link = arm.base_link_inertial
        self._link_mass, self._link_com = link.mass, np.asarray(link.com, dtype=float)

    def wrench(self, data: mujoco.MjData) -> np.ndarray:
        """(6,) ``[F, T]`` of the data's current state."""
        R_wb = data.xmat[self.base].reshape(3, 3)
        R_bs = R_wb.T @ data.site_xmat[self.site].reshape(3, 3)
        p_s = R_wb.T @ (data.site_xpos[self.site] - data.xpos[self.base])
        f = -R_bs @ data.sensordata[self._f]  # sensors: trunk on arm, site frame
        tau = -R_bs @ data.sensordata[self._t] + cross(p_s, f)
        f_link = self._link_mass * (R_wb[2] * -GRAVITY)  # R_wb^T (0, 0, -g)
        return np.concatenate([f + f_link, tau + cross(self._link_com, f_link)])


def mount_wrench_mujoco(
    desc: RobotDescription, model: mujoco.MjModel, data: mujoco.MjData
) -> np.ndarray:
    """(6,) ``MountSensor(desc, model).wrench(data)``, for one reading."""
    return MountSensor(desc, model).wrench(data)
