"""Pinocchio model of ALMA, built joint by joint from the ``RobotDescription``.

Joint order equals the description's depth-first body order, which is also MuJoCo's, so
joint ``k`` of one model is joint ``k`` of the other. The root is a free flyer named
``root_joint``; the description's public sites become operational frames (``LF_FOOT``,
``arm_mount``, ``ee``, ...). Armature (reflected rotor inertia) is set in
``model.armature``, which ``pin.crba`` adds to the mass-matrix diagonal like MuJoCo does.
Coordinates differ from MuJoCo's for the base: see ``lab.robot.conventions``.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from lab.robot.description import RobotDescription
from lab.robot.mujoco_model import PUBLIC_SITES


def _se3(p: np.ndarray, R: np.ndarray) -> pin.SE3:
    return pin.SE3(np.asarray(R, dtype=float), np.asarray(p, dtype=float))


def _revolute(axis: np.ndarray):
    a = np.asarray(axis, dtype=float)
    for k, joint in enumerate((pin.JointModelRX, pin.JointModelRY, pin.JointModelRZ)):
        e = np.zeros(3)
        e[k] = 1.0
        if np.allclose(a, e):
            return joint()
    return pin.JointModelRevoluteUnaligned(a)


def build_pinocchio(desc: RobotDescription, gravity: float = 9.81) -> pin.Model:
    """The floating-base Pinocchio model of ``desc`` (gravity along world -z)."""
    model = pin.Model()
    model.name = desc.name
    joint_of: dict[str, int] = {}  # body name -> the joint it moves with
    frame_of: dict[str, int] = {}  # body name -> its body frame id
    armature: list[float] = [0.0] * 6
    for b in desc.bodies:
        if b.joint is None:
            jid = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "root_joint")
        else:
            # Every joint sits at its body's origin, so body frame == joint frame.
            assert b.parent is not None
            j = b.joint
            jid = model.addJoint(
                joint_of[b.parent],
                _revolute(j.axis),
                _se3(b.pose.p, b.pose.R),
                j.name,
                np.array([j.effort]),
                np.array([j.velocity]),
                np.array([j.lower]),
                np.array([j.upper]),
            )
            armature.append(j.armature)
        joint_of[b.name] = jid
        inertia = pin.Inertia(b.inertial.mass, b.inertial.com, b.inertial.I)
        model.appendBodyToJoint(jid, inertia, pin.SE3.Identity())
        joint_frame = model.addJointFrame(jid, frame_of[b.parent] if b.parent else 0)
        body_frame = model.addBodyFrame(b.name, jid, pin.SE3.Identity(), joint_frame)
        frame_of[b.name] = body_frame
        for site, pose in b.sites.items():
            if site in PUBLIC_SITES:
                model.addFrame(
                    pin.Frame(site, jid, body_frame, _se3(pose.p, pose.R), pin.FrameType.OP_FRAME)
                )
    model.armature = np.array(armature)
    model.gravity = pin.Motion(np.array([0.0, 0.0, -gravity]), np.zeros(3))
    return model
