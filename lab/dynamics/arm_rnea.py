"""The arm's inverse dynamics as a CasADi function (the MPC's torque bound and the wrench
prediction's model), equal to ``pinocchio.rnea`` with the base fixed."""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
import pinocchio as pin

from lab.robot.arm import require_arm
from lab.robot.casadi_kinematics import _axis_of, axis_angle_matrix, rpy_matrix
from lab.robot.description import RobotDescription
from lab.robot.hand_load import HandLoad
from lab.robot.pinocchio_model import build_pinocchio


def _body_force(m: Any, c: Any, I_c: Any, vel: tuple[Any, Any], acc: tuple[Any, Any]) -> tuple:
    """The force and moment ``(f, n)`` a body of mass ``m``, centre of mass ``c`` and
    rotational inertia ``I_c`` about it needs for the spatial velocity ``vel = (v, w)``
    and acceleration ``acc = (dv, dw)`` (its joint's frame, about its origin):
    ``I (dv, dw) + (v, w) x* I (v, w)``."""
    I_o = I_c - m * ca.skew(c) @ ca.skew(c)  # about the joint origin

    def times_inertia(lin: Any, ang: Any) -> Any:
        return m * (lin - ca.cross(c, ang)), m * ca.cross(c, lin) + I_o @ ang

    v, w = vel
    h_lin, h_ang = times_inertia(v, w)
    f_lin, f_ang = times_inertia(*acc)
    return f_lin + ca.cross(w, h_lin), f_ang + ca.cross(w, h_ang) + ca.cross(v, h_lin)


def _link_force(inertia: pin.Inertia, vel: tuple[Any, Any], acc: tuple[Any, Any]) -> tuple:
    """``_body_force`` of a link's Pinocchio ``inertia``."""
    return _body_force(float(inertia.mass), ca.DM(inertia.lever), ca.DM(inertia.inertia), vel, acc)


def arm_inverse_dynamics_function(
    desc: RobotDescription, model: pin.Model | None = None
) -> ca.Function:
    """``arm_rnea(roll_pitch (2,), q, qd, qdd (n,), load) -> tau (n,)``: the arm's joint
    torques (Nm) by the recursive Newton-Euler algorithm in CasADi, with the base fixed (base
    velocity and acceleration ignored, as in the wrench prediction) and gravity rotated into
    the base frame by the base roll and pitch (``R_world_base = Rz Ry Rx``; yaw does not
    change it). Built from the Pinocchio model's joint placements, link inertias and
    armature, so it equals ``pinocchio.rnea`` of the full model at zero base velocity and
    acceleration (a test checks it to 1e-9). ``load`` (kg): a point mass at the end-effector,
    ``(load, p_ee, 0)`` on the ``ee`` frame's joint body, as ``HandLoad.apply`` adds it.

    Spatial vectors are ``(linear, angular)`` in each joint's frame, about its origin; a
    joint ``i`` with placement ``(R_i, p_i)`` in its parent's frame and revolute axis
    ``a_i``::

        forward:  w_i = R^T w_p + a qd_i,          v_i = R^T (v_p + w_p x p)
                  dw_i = R^T dw_p + a qdd_i + w_i x a qd_i
                  dv_i = R^T (dv_p + dw_p x p) + v_i x a qd_i       (dv_0 = -g_base)
        body:     (f_i, n_i) = I_i (dv_i, dw_i) + (v_i, w_i) x* I_i (v_i, w_i)
        backward: tau_i = a . n_i + armature_i qdd_i,
                  f_p += R f_i,   n_p += R n_i + p x R f_i
    """
    arm = require_arm(desc)
    pm: pin.Model = model if model is not None else build_pinocchio(desc)
    ids = [pm.getJointId(j) for j in arm.joints]
    n = len(ids)
    pos = {jid: i for i, jid in enumerate(ids)}
    if pm.parents[ids[0]] != 1 or any(pm.parents[j] not in pos for j in ids[1:]):
        raise RuntimeError(f"arm joints {arm.joints} are not a subtree on the base")
    rp, q, qd, qdd = (ca.SX.sym(nm, k) for nm, k in (("rp", 2), ("q", n), ("qd", n), ("qdd", n)))
    load, hand = ca.SX.sym("load"), HandLoad.of(pm)
    if hand.joint not in pos:
        raise RuntimeError(f"the end-effector is not on an arm joint of {arm.joints}")
    g = float(np.linalg.norm(pm.gravity.linear))
    g_b = rpy_matrix(ca.vertcat(rp[0], rp[1], 0.0)).T @ ca.DM([0.0, 0.0, -g])
    zero = ca.DM.zeros(3)
    R_of: dict[int, Any] = {}
    p_of: dict[int, Any] = {}
    vel: dict[int, tuple[Any, Any]] = {}
    acc: dict[int, tuple[Any, Any]] = {}
    for i, jid in enumerate(ids):
        M = pm.jointPlacements[jid]
        a = ca.DM(_axis_of(pm.joints[jid]))
        R = ca.DM(M.rotation) @ axis_angle_matrix(_axis_of(pm.joints[jid]), q[i])
        p = ca.DM(M.translation)
        parent = pm.parents[jid]
        vp, wp = vel[parent] if parent in pos else (zero, zero)
        dvp, dwp = acc[parent] if parent in pos else (-g_b, zero)
        w = R.T @ wp + a * qd[i]
        v = R.T @ (vp + ca.cross(wp, p))
        acc[jid] = (
            R.T @ (dvp + ca.cross(dwp, p)) + ca.cross(v, a * qd[i]),
            R.T @ dwp + a * qdd[i] + ca.cross(w, a * qd[i]),
        )
        vel[jid] = (v, w)
        R_of[jid], p_of[jid] = R, p
    force = {jid: _link_force(pm.inertias[jid], vel[jid], acc[jid]) for jid in ids}
    j = hand.joint
    held = _body_force(load, ca.DM(hand.at), ca.DM.zeros(3, 3), vel[j], acc[j])
    force[j] = (force[j][0] + held[0], force[j][1] + held[1])
    tau: list[Any] = [None] * n
    for i in reversed(range(n)):
        jid = ids[i]
        f_lin, f_ang = force[jid]
        a = ca.DM(_axis_of(pm.joints[jid]))
        tau[i] = ca.dot(a, f_ang) + float(pm.armature[pm.idx_vs[jid]]) * qdd[i]
        parent = pm.parents[jid]
        if parent in pos:
            R, p = R_of[jid], p_of[jid]
            f_p = R @ f_lin
            pl, pa = force[parent]
            force[parent] = (pl + f_p, pa + R @ f_ang + ca.cross(p, f_p))
    return ca.Function(
        "arm_rnea",
        [rp, q, qd, qdd, load],
        [ca.vertcat(*tau)],
        ["roll_pitch", "q", "qd", "qdd", "load"],
        ["tau"],
    )
