"""Symbolic (CasADi) forward kinematics of ALMA's arm, for the MPC.

pip ``pin`` ships without ``pinocchio.casadi``, so we walk the Pinocchio model's joint
placements ourselves: for a frame attached to joint ``k``,

    T_base_frame(q) = prod_{j on the chain base -> k} ( M_j  Rot(axis_j, q_j) )  M_frame

where ``M_j`` is ``model.jointPlacements[j]`` (joint j in its parent joint's frame) and
``M_frame`` the frame's placement in its joint. A test checks it against Pinocchio and
MuJoCo to ~1e-15.

The base pose used by the MPC (paper eq. 2) is ``[p_x, p_y, p_z, r_x, r_y, r_z]`` with
``(r_x, r_y, r_z)`` = roll, pitch, yaw and ``R_world_base = Rz(r_z) Ry(r_y) Rx(r_x)``.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
import pinocchio as pin

from lab.robot.arm import require_arm
from lab.robot.description import RobotDescription
from lab.robot.pinocchio_model import build_pinocchio

Expr = Any  # a CasADi SX/MX/DM expression (casadi's own annotations are too narrow)


def _axis_of(joint: pin.JointModel) -> np.ndarray:
    short = joint.shortname()
    if short == "JointModelRX":
        return np.array([1.0, 0.0, 0.0])
    if short == "JointModelRY":
        return np.array([0.0, 1.0, 0.0])
    if short == "JointModelRZ":
        return np.array([0.0, 0.0, 1.0])
    if short == "JointModelRevoluteUnaligned":
        return np.asarray(joint.extract().axis, dtype=float)
    raise ValueError(f"joint type {short} is not a revolute joint")


def axis_angle_matrix(axis: np.ndarray, angle: Expr) -> Expr:
    """Rodrigues: R = I + sin(a) K + (1 - cos(a)) K^2 for the unit ``axis``."""
    x, y, z = (float(v) for v in axis)
    K = ca.DM([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return ca.DM.eye(3) + ca.sin(angle) * K + (1.0 - ca.cos(angle)) * (K @ K)


def rpy_matrix(rpy: Expr) -> Expr:
    """R = Rz(yaw) Ry(pitch) Rx(roll) for ``rpy`` = (roll, pitch, yaw)."""
    r, p, y = rpy[0], rpy[1], rpy[2]
    Rx = ca.vertcat(
        ca.horzcat(1, 0, 0),
        ca.horzcat(0, ca.cos(r), -ca.sin(r)),
        ca.horzcat(0, ca.sin(r), ca.cos(r)),
    )
    Ry = ca.vertcat(
        ca.horzcat(ca.cos(p), 0, ca.sin(p)),
        ca.horzcat(0, 1, 0),
        ca.horzcat(-ca.sin(p), 0, ca.cos(p)),
    )
    Rz = ca.vertcat(
        ca.horzcat(ca.cos(y), -ca.sin(y), 0),
        ca.horzcat(ca.sin(y), ca.cos(y), 0),
        ca.horzcat(0, 0, 1),
    )
    return Rz @ Ry @ Rx


def frame_in_base(model: pin.Model, frame: str, q_chain: Expr) -> tuple[Expr, Expr, list[str]]:
    """Symbolic position (3,) and rotation (3, 3) of ``frame`` in the base (root joint)
    frame, as functions of ``q_chain`` (the joints from the base to the frame, in model
    order). Returns also the chain's joint names."""
    if not model.existFrame(frame):
        raise ValueError(f"no frame {frame!r} in model {model.name!r}")
    f = model.frames[model.getFrameId(frame)]
    chain: list[int] = []
    j = f.parentJoint
    while j > 1:  # joint 1 is the free-flyer root
        chain.append(j)
        j = model.parents[j]
    chain.reverse()
    if q_chain.shape[0] != len(chain):
        raise ValueError(f"frame {frame!r} needs {len(chain)} joint values, got {q_chain.shape}")
    R: Expr = ca.DM.eye(3)
    p: Expr = ca.DM.zeros(3)
    for k, jid in enumerate(chain):
        M = model.jointPlacements[jid]
        p = p + R @ ca.DM(M.translation)
        R = R @ ca.DM(M.rotation) @ axis_angle_matrix(_axis_of(model.joints[jid]), q_chain[k])
    p = p + R @ ca.DM(f.placement.translation)
    R = R @ ca.DM(f.placement.rotation)
    return p, R, [model.names[jid] for jid in chain]


def arm_fk_function(desc: RobotDescription, model: pin.Model | None = None) -> ca.Function:
    """``arm_fk(q_arm (N,)) -> (p_ee_base (3,), R_ee_base (3, 3))``: the arm's tool point
    in the base frame. Raises ValueError for the arm-less configuration ``none``."""
    arm = require_arm(desc)
    model = model or build_pinocchio(desc)
    q = ca.SX.sym("q_arm", len(arm.joints))
    p, R, names = frame_in_base(model, arm.ee_site, q)
    if tuple(names) != arm.joints:
        raise RuntimeError(f"arm chain {names} differs from {arm.joints}")
    return ca.Function("arm_fk", [q], [p, R], ["q_arm"], ["p_ee_base", "R_ee_base"])


def ee_world_function(desc: RobotDescription, model: pin.Model | None = None) -> ca.Function:
    """``ee_world(base_pose (6,) = [p, roll, pitch, yaw], q_arm (N,)) -> p_ee_world (3,)``,
    the MPC's end-effector map (paper eq. 2 state)."""
    fk = arm_fk_function(desc, model)
    base = ca.SX.sym("base_pose", 6)
    q = ca.SX.sym("q_arm", fk.size1_in(0))
    p_ee_base = fk(q)[0]
    p = base[0:3] + rpy_matrix(base[3:6]) @ p_ee_base
    return ca.Function("ee_world", [base, q], [p], ["base_pose", "q_arm"], ["p_ee_world"])
