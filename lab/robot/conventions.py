"""The only place that knows how MuJoCo and Pinocchio coordinates of ALMA differ.

Both models come from one ``RobotDescription`` and number the revolute joints identically
(depth-first body order: LF, RF, LH, RH legs x HAA, HFE, KFE, then SH_ROT, SH_FLE, EL_FLE,
FA_ROT). They differ only at the floating base:

=================  =====================================  =====================================
                   MuJoCo                                 Pinocchio
=================  =====================================  =====================================
base orientation   qpos[3:7] = (w, x, y, z)               q[3:7] = (x, y, z, w)
base linear vel.   qvel[0:3], world frame                 v[0:3], base frame
base angular vel.  qvel[3:6], base frame                  v[3:6], base frame
=================  =====================================  =====================================

So ``v_pin = T(q) v_mj`` with ``T = blockdiag(R_wb^T, I_3, I_n)`` and, because kinetic
energy and power are frame-independent, ``M_mj = T^T M_pin T`` and ``tau_mj = T^T tau_pin``
for any generalized force (gravity, bias, actuation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.arrays import Array, copy, empty, namespace
from lab.robot.spatial import cross, quat_to_matrix

BASE_NQ = 7  # position (3) + unit quaternion (4)
BASE_NV = 6  # linear (3) + angular (3) velocity


def quat_wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q)
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def base_rotation(qpos_mj: np.ndarray) -> np.ndarray:
    """R_world_base (3, 3) from a MuJoCo qpos."""
    return quat_to_matrix(np.asarray(qpos_mj)[3:7])


def qpos_mj_to_pin(qpos_mj: np.ndarray) -> np.ndarray:
    q = np.array(qpos_mj, dtype=float, copy=True)
    q[3:7] = quat_wxyz_to_xyzw(q[3:7])
    return q


def velocity_map(qpos_mj: np.ndarray, nv: int) -> np.ndarray:
    """T (nv, nv) such that ``v_pin = T @ qvel_mj``."""
    T = np.eye(nv)
    T[0:3, 0:3] = base_rotation(qpos_mj).T
    return T


def qvel_mj_to_pin(qpos_mj: np.ndarray, qvel_mj: np.ndarray) -> np.ndarray:
    v = np.array(qvel_mj, dtype=float, copy=True)
    v[0:3] = base_rotation(qpos_mj).T @ v[0:3]
    return v


def qacc_mj_to_pin(qpos_mj: np.ndarray, qvel_mj: np.ndarray, qacc_mj: np.ndarray) -> np.ndarray:
    """Pinocchio acceleration of a MuJoCo motion: ``a_pin = T a_mj + dT/dt v_mj``.

    Only the base linear part differs: d/dt (R^T v_world) = R^T a_world - w_b x v_base,
    with w_b the base angular velocity in the base frame (MuJoCo qvel[3:6]).
    """
    R = base_rotation(qpos_mj)
    a = np.array(qacc_mj, dtype=float, copy=True)
    v_lin_base = R.T @ np.asarray(qvel_mj)[0:3]
    a[0:3] = R.T @ a[0:3] - cross(np.asarray(qvel_mj)[3:6], v_lin_base)
    return a


def mass_matrix_pin_to_mj(qpos_mj: np.ndarray, M_pin: np.ndarray) -> np.ndarray:
    T = velocity_map(qpos_mj, M_pin.shape[0])
    return T.T @ M_pin @ T


def generalized_force_pin_to_mj(qpos_mj: np.ndarray, tau_pin: np.ndarray) -> np.ndarray:
    T = velocity_map(qpos_mj, tau_pin.shape[0])
    return T.T @ tau_pin


def quat_wxyz_to_matrix_batch(q_wxyz: Array) -> Array:
    """(N, 4) quaternions (w, x, y, z), normalised here -> (N, 3, 3) rotation matrices
    (numpy arrays or torch tensors, ``lab.arrays``)."""
    q = q_wxyz / namespace(q_wxyz).linalg.norm(q_wxyz, axis=-1, keepdims=True)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    R = empty(q, (q.shape[0], 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def base_pose_mj(qpos: Array) -> tuple[Array, Array]:
    """Batch (N, nq) MuJoCo qpos -> base position (N, 3) and R_world_base (N, 3, 3)."""
    return copy(qpos[:, 0:3]), quat_wxyz_to_matrix_batch(qpos[:, 3:7])


def base_twist_mj(qvel: Array) -> tuple[Array, Array]:
    """Batch (N, nv) MuJoCo qvel -> base linear velocity (world frame) and angular
    velocity (base frame), (N, 3) each."""
    return copy(qvel[:, 0:3]), copy(qvel[:, 3:6])


def set_base_pose_mj(qpos: Array, pos: Array, yaw: Array) -> None:
    """Write base positions (N, 3) and headings (N,) (level base) into MuJoCo qpos (N, nq)."""
    xp = namespace(qpos, yaw)
    qpos[:, 0:3] = pos
    qpos[:, 3] = xp.cos(0.5 * yaw)
    qpos[:, 4:6] = 0.0
    qpos[:, 6] = xp.sin(0.5 * yaw)


@dataclass(frozen=True)
class JointLayout:
    """Index ranges of ALMA's generalized coordinates (identical in MuJoCo and Pinocchio
    apart from the base block). ``leg_*`` / ``arm_*`` slices index qpos/q and qvel/v."""

    n_leg: int
    n_arm: int

    @property
    def nq(self) -> int:
        return BASE_NQ + self.n_leg + self.n_arm

    @property
    def nv(self) -> int:
        return BASE_NV + self.n_leg + self.n_arm

    @property
    def base_q(self) -> slice:
        return slice(0, BASE_NQ)

    @property
    def base_v(self) -> slice:
        return slice(0, BASE_NV)

    @property
    def leg_q(self) -> slice:
        return slice(BASE_NQ, BASE_NQ + self.n_leg)

    @property
    def leg_v(self) -> slice:
        return slice(BASE_NV, BASE_NV + self.n_leg)

    @property
    def arm_q(self) -> slice:
        return slice(BASE_NQ + self.n_leg, self.nq)

    @property
    def arm_v(self) -> slice:
        return slice(BASE_NV + self.n_leg, self.nv)

    @property
    def leg_ctrl(self) -> slice:
        return slice(0, self.n_leg)

    @property
    def arm_ctrl(self) -> slice:
        return slice(self.n_leg, self.n_leg + self.n_arm)

    @staticmethod
    def of(desc) -> JointLayout:
        return JointLayout(len(desc.leg_joint_names), len(desc.arm_joint_names))
