"""Differential IK of the arm with mink: dragged target -> reachable target, posture and
MPC warm start (for reachability and warm starts; the MPC does the control).

``ArmIk.solve(target_w, base_pose, q_init)`` works on the MuJoCo model of ALMA with the
base welded at the origin (``build_welded_mujoco``), in the base frame: the world target is
moved into the base frame with the measured base pose ``[p, roll, pitch, yaw]``
(``R = Rz Ry Rx``), so only the arm joints move (the leg joints are frozen by a mink
``DofFreezingTask`` constraint). Each iteration solves the mink QP (daqp)

    min_dq  |J_ee dq + e_ee|^2 + lambda |dq|^2 + c_post |dq - (q_nom - q)|^2
    s.t.    joint limits (mink ConfigurationLimit),  dq_legs = 0

with ``e_ee`` the end-effector position error (orientation free). It stops when the step
is below ``tol``; the end-effector point then reached is the *reachable target*, and
``IkResult.distance_m`` is its distance to the asked one. Targets are first clamped by
``lab.control.workspace.Workspace`` (out of the trunk, into the arm's shell) and non-finite
targets keep the current end-effector position.
"""

from __future__ import annotations

from dataclasses import dataclass

import mink
import mujoco
import numpy as np

from lab.control.workspace import Workspace
from lab.robot.arm import require_arm
from lab.robot.casadi_kinematics import arm_fk_function
from lab.robot.description import RobotDescription
from lab.robot.mujoco_model import SimOptions, stand_qpos, to_mjcf
from lab.robot.spatial import matrix_to_quat, rpy_to_matrix


def welded_spec(
    desc: RobotDescription,
    base_pos: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0),
    base_rpy: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0),
    options: SimOptions | None = None,
) -> mujoco.MjSpec:
    """ALMA's model (``mujoco.MjSpec``) with the free joint removed: the base is welded to
    the world at ``base_pos`` (m) with orientation ``R = Rz Ry Rx (base_rpy)``. ``qpos``
    then holds only the revolute joints (index them by name:
    ``model.joint(name).qposadr``); the ``stand`` keyframe keeps the nominal leg and arm
    posture."""
    spec = mujoco.MjSpec.from_string(to_mjcf(desc, None, options))
    root = spec.body(desc.root.name)
    if root is None:
        raise RuntimeError(f"root body {desc.root.name!r} not found in the MJCF")
    for joint in list(root.joints):
        if joint.type == mujoco.mjtJoint.mjJNT_FREE:
            spec.delete(joint)
    root.pos = np.asarray(base_pos, dtype=float).reshape(3)
    root.quat = matrix_to_quat(rpy_to_matrix(base_rpy))
    key = spec.key("stand")
    if key is None:
        raise RuntimeError("keyframe 'stand' not found in the MJCF")
    key.qpos = stand_qpos(desc)[7:]
    return spec


def build_welded_mujoco(
    desc: RobotDescription,
    base_pos: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0),
    base_rpy: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0),
    options: SimOptions | None = None,
) -> mujoco.MjModel:
    """Compiled ``welded_spec`` (tests, benchmarks, IK). Compiled from the spec itself: its
    XML export rounds numbers to 6 digits."""
    return welded_spec(desc, base_pos, base_rpy, options).compile()


@dataclass(frozen=True)
class IkResult:
    """``q`` (n,) arm joints reaching ``reachable_w`` (3,) (world), ``asked_w`` (3,) the
    target as given, ``distance_m`` = |asked - reachable| (0 when the asked target was not
    finite), ``status``: ``ok`` (reached within ``tol_m``), ``clamped`` (unreachable: the
    closest reachable point is returned) or ``invalid_target`` (non-finite: current
    end-effector position kept)."""

    q: np.ndarray
    reachable_w: np.ndarray
    asked_w: np.ndarray
    distance_m: float
    iterations: int
    status: str


class ArmIk:
    """mink differential IK of the arm (module docstring), one per arm configuration."""

    def __init__(
        self,
        desc: RobotDescription,
        posture_cost: float = 1e-3,
        damping: float = 1e-4,
        max_iters: int = 60,
        tol: float = 1e-4,
        tol_m: float = 1e-3,
    ) -> None:
        arm = require_arm(desc, "for IK")
        if not (posture_cost >= 0.0 and damping >= 0.0 and max_iters >= 1 and tol > 0.0):
            raise ValueError(
                "need posture_cost >= 0, damping >= 0, max_iters >= 1 and tol > 0; got "
                f"{posture_cost}, {damping}, {max_iters}, {tol}"
            )
        self.desc = desc
        self.arm = arm
        self.max_iters, self.tol, self.tol_m, self.damping = max_iters, tol, tol_m, damping
        self.model = build_welded_mujoco(desc)
        m = self.model
        self.arm_qpos = np.array([m.joint(j).qposadr[0] for j in arm.joints])
        leg_dofs = [int(m.joint(j).dofadr[0]) for j in desc.leg_joint_names]
        self.configuration = mink.Configuration(m, m.key("stand").qpos.copy())
        self.ee_task = mink.FrameTask(
            arm.ee_site, "site", position_cost=1.0, orientation_cost=0.0, lm_damping=1e-3
        )
        self.posture_task = mink.PostureTask(m, cost=posture_cost)
        self.posture_task.set_target(m.key("stand").qpos.copy())
        self.freeze = mink.DofFreezingTask(m, dof_indices=leg_dofs)
        self.limits = [mink.ConfigurationLimit(m, gain=0.95, min_distance_from_limits=0.05)]
        # The IK finds the closest reachable point itself: clamp only out of the trunk
        # (the shell at the full reach is a no-op safety net).
        self.workspace = Workspace.of(desc, arm_fk_function(desc), margin=0.0)
        self.ee_site = m.site(arm.ee_site).id

    def nominal_posture(self) -> np.ndarray:
        """(n,) the arm's rest posture (the MPC's nominal joint configuration)."""
        return np.array(self.arm.rest_q, dtype=float)

    def ee_base(self, q: np.ndarray) -> np.ndarray:
        """(3,) end-effector position in the base frame at arm joints ``q``."""
        qpos = self.configuration.q.copy()
        qpos[self.arm_qpos] = q
        self.configuration.update(qpos)
        return self.configuration.data.site_xpos[self.ee_site].copy()

    def solve(
        self,
        target_w: np.ndarray,
        base_pose: np.ndarray,
        q_init: np.ndarray | None = None,
        q_nominal: np.ndarray | None = None,
    ) -> IkResult:
        """Reachable target and joints for ``target_w`` (3,) (world), base at ``base_pose``
        (6,); starts from ``q_init`` (default: the nominal posture) and regularises towards
        ``q_nominal`` (default: the rest posture). Never raises for bad targets."""
        b = np.asarray(base_pose, dtype=float).ravel()
        if b.shape != (6,) or not np.all(np.isfinite(b)):
            raise ValueError(f"base_pose must be 6 finite numbers [p, rpy], got {base_pose!r}")
        R = rpy_to_matrix(b[3:6])
        q0 = self.nominal_posture() if q_init is None else np.asarray(q_init, dtype=float)
        if q0.shape != (len(self.arm.joints),) or not np.all(np.isfinite(q0)):
            q0 = self.nominal_posture()
        lo = self.model.jnt_range[self._arm_jnt_ids(), 0] + 0.05
        hi = self.model.jnt_range[self._arm_jnt_ids(), 1] - 0.05
        q0 = np.clip(q0, lo, hi)
        try:
            asked = np.array(target_w, dtype=float).reshape(3)
        except (ValueError, TypeError):
            asked = np.full(3, np.nan)
        if not np.all(np.isfinite(asked)):
            p_b = self.ee_base(q0)
            return IkResult(q0, b[0:3] + R @ p_b, asked, 0.0, 0, "invalid_target")
        goal_b = self.workspace.clamp_base(((asked - b[0:3]) @ R)[None, :])[0]

        post = self.model.key("stand").qpos.copy()
        q_nom = self.nominal_posture() if q_nominal is None else np.asarray(q_nominal, float)
        if q_nom.shape == q0.shape and np.all(np.isfinite(q_nom)):
            post[self.arm_qpos] = np.clip(q_nom, lo, hi)
        self.posture_task.set_target(post)
        q, it = self._descend(q0, goal_b, lo, hi)
        dist_b = float(np.linalg.norm(self.ee_base(q) - goal_b))
        if dist_b > self.tol_m:
            # Second start with the shoulder turned towards the goal: the first may sit in
            # a local minimum (e.g. a goal behind the arm needs SH_ROT ~ pi).
            d = goal_b - self.workspace.shoulder_b
            q1 = self.nominal_posture()
            q1[0] = np.clip(np.arctan2(d[1], d[0]), lo[0], hi[0])
            q1 = np.clip(q1, lo, hi)
            q_alt, it_alt = self._descend(q1, goal_b, lo, hi)
            it += it_alt
            if float(np.linalg.norm(self.ee_base(q_alt) - goal_b)) < dist_b:
                q = q_alt
        reach_w = b[0:3] + R @ self.ee_base(q)
        dist = float(np.linalg.norm(reach_w - asked))
        status = "ok" if dist <= self.tol_m else "clamped"
        return IkResult(q, reach_w, asked, dist, it, status)

    def _descend(
        self, q0: np.ndarray, goal_b: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> tuple[np.ndarray, int]:
        """mink iterations from ``q0`` towards ``goal_b`` (base frame); (q, iterations)."""
        qpos = self.model.key("stand").qpos.copy()
        qpos[self.arm_qpos] = q0
        self.configuration.update(qpos)
        self.ee_task.set_target(mink.SE3.from_translation(goal_b))
        it, err_prev = 0, np.inf
        for it in range(1, self.max_iters + 1):  # noqa: B007 - the count is reported
            try:
                v = mink.solve_ik(
                    self.configuration,
                    [self.ee_task, self.posture_task],
                    dt=1.0,
                    solver="daqp",
                    damping=self.damping,
                    limits=self.limits,
                    constraints=[self.freeze],
                )
            except mink.MinkError:
                break
            if not np.all(np.isfinite(v)):
                break
            self.configuration.integrate_inplace(v, 1.0)
            err = float(np.linalg.norm(self.configuration.data.site_xpos[self.ee_site] - goal_b))
            # Stop on a vanishing step, or once the error stalls (unreachable goals keep a
            # small null-space motion from the posture task).
            if float(np.abs(v).max()) < self.tol or err_prev - err < 1e-7:
                break
            err_prev = err
        return np.clip(self.configuration.q[self.arm_qpos].copy(), lo, hi), it

    def _arm_jnt_ids(self) -> np.ndarray:
        return np.array([self.model.joint(j).id for j in self.arm.joints])
