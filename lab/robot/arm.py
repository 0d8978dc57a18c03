"""The DynaArm-like 4-DOF arm and its configurations (paper Sec. IV-C).

Kinematics (our authoring of the public DynaArm facts in ``constants``): in the zero
configuration the whole arm points straight up from its mount on the base.

    mount (on the base) --ARM_BASE_HEIGHT--> SH_ROT (axis z)
    --ARM_SHOULDER_HEIGHT--> SH_FLE (axis y) --upper arm 0.412 m--> EL_FLE (axis y)
    --(forearm - 0.25 m)--> FA_ROT (axis z, along the forearm) --0.25 m--> flange

so positive SH_FLE / EL_FLE tip the arm forward (towards +x of the base). The end-effector
point ``ee`` is the tool centre point of each configuration. Link inertias are solid
cylinders of the documented masses along each segment.

Configurations:
    none   bare ANYmal (training)            light  arm without end-effector
    heavy  3 kg end-effector (paper default)  long   forearm 0.6 m, tube mass scaled
    wrist  1.8 kg wrist                      brick  a fixed 2.3 kg brick at the flange
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from lab.robot import constants as C
from lab.robot.description import ArmSpec, Body, Geom, Joint, RobotDescription
from lab.robot.spatial import (
    Inertial,
    Pose,
    box_inertia,
    cylinder_inertia_z,
    sphere_inertia,
)


@dataclass(frozen=True)
class ArmConfig:
    name: str
    description: str
    forearm_length: float = C.ARM_FOREARM_LENGTH
    payload: str = "none"  # none | heavy | wrist | brick


ARM_CONFIGS: dict[str, ArmConfig | None] = {
    "none": None,
    "light": ArmConfig("light", "DynaArm without end-effector (7.4 kg)"),
    "heavy": ArmConfig(
        "heavy", "DynaArm with a 3 kg end-effector (paper default)", payload="heavy"
    ),
    "long": ArmConfig(
        "long",
        "forearm lengthened to 0.6 m, forearm tube mass scaled, no end-effector",
        forearm_length=C.LONG_FOREARM_LENGTH,
    ),
    "wrist": ArmConfig("wrist", "DynaArm with a 1.8 kg wrist", payload="wrist"),
    "brick": ArmConfig("brick", "DynaArm holding a fixed 2.3 kg brick", payload="brick"),
}
ARM_CONFIG_NAMES = tuple(ARM_CONFIGS)
ARMED_CONFIG_NAMES = tuple(name for name, cfg in ARM_CONFIGS.items() if cfg is not None)


def require_arm(desc: RobotDescription, purpose: str = "") -> ArmSpec:
    """``desc.arm``; ValueError naming the configurations that have one when the robot has
    none (``purpose``, e.g. "to plan for", completes the message)."""
    if desc.arm is None:
        what = f" {purpose}" if purpose else ""
        raise ValueError(
            f"arm configuration 'none' has no arm{what}; use one of {list(ARMED_CONFIG_NAMES)}"
        )
    return desc.arm


_ARM_RGBA = (0.85, 0.45, 0.1, 1.0)
_PAYLOAD_RGBA = (0.25, 0.25, 0.3, 1.0)


def resolve_arm_config(name: str) -> ArmConfig | None:
    """The configuration called ``name``; ValueError listing the valid names otherwise."""
    if not isinstance(name, str) or name not in ARM_CONFIGS:
        raise ValueError(
            f"unknown arm configuration {name!r}; valid configurations: {list(ARM_CONFIGS)}"
        )
    return ARM_CONFIGS[name]


def _segment(name: str, mass: float, radius: float, length: float) -> tuple[Inertial, Geom]:
    """A solid cylinder from the body origin along +z, as inertia and a capsule geom."""
    com = np.array([0.0, 0.0, 0.5 * length])
    inertial = Inertial(mass, com, cylinder_inertia_z(mass, radius, length))
    geom = Geom(
        f"{name}_geom",
        "capsule",
        (radius, 0.5 * length),
        Pose(com, np.eye(3)),
        collision=True,
        visual=True,
        rgba=_ARM_RGBA,
    )
    return inertial, geom


def _joint(name: str, axis: tuple[float, float, float]) -> Joint:
    lo, hi = C.ARM_JOINT_LIMITS[name]
    return Joint(
        name=name,
        axis=np.array(axis, dtype=float),
        lower=lo,
        upper=hi,
        effort=C.ARM_EFFORT_NM,
        velocity=C.ARM_VELOCITY_RAD_S,
        group="arm",
        armature=C.ARM_ARMATURE,
    )


def _attach_payload(forearm: Body, flange: np.ndarray, payload: str) -> np.ndarray:
    """Add the end-effector ``payload`` past the ``flange`` (forearm frame) to the forearm's
    inertia and geoms: a heavy sphere, a wrist cylinder, a brick, or nothing ("none").
    Returns where the end-effector point is (the sphere's or the brick's centre, the
    wrist's tip, or the flange)."""
    ee = flange.copy()
    if payload == "heavy":
        centre = flange + np.array([0.0, 0.0, C.HEAVY_EE_RADIUS])
        forearm.inertial = forearm.inertial + Inertial(
            C.HEAVY_EE_MASS, centre, sphere_inertia(C.HEAVY_EE_MASS, C.HEAVY_EE_RADIUS)
        )
        forearm.geoms.append(
            Geom("ee_heavy", "sphere", (C.HEAVY_EE_RADIUS,), Pose(centre, np.eye(3)),
                 True, True, _PAYLOAD_RGBA)
        )  # fmt: skip
        ee = centre
    elif payload == "wrist":
        centre = flange + np.array([0.0, 0.0, 0.5 * C.WRIST_LENGTH])
        forearm.inertial = forearm.inertial + Inertial(
            C.WRIST_MASS, centre,
            cylinder_inertia_z(C.WRIST_MASS, C.WRIST_RADIUS, C.WRIST_LENGTH),
        )  # fmt: skip
        forearm.geoms.append(
            Geom("ee_wrist", "cylinder", (C.WRIST_RADIUS, 0.5 * C.WRIST_LENGTH),
                 Pose(centre, np.eye(3)), True, True, _PAYLOAD_RGBA)
        )  # fmt: skip
        ee = flange + np.array([0.0, 0.0, C.WRIST_LENGTH])
    elif payload == "brick":
        sx, sy, sz = C.BRICK_SIZE  # long side along the base's x in the zero pose
        centre = flange + np.array([0.0, 0.0, 0.5 * sz])
        forearm.inertial = forearm.inertial + Inertial(
            C.BRICK_MASS, centre, box_inertia(C.BRICK_MASS, C.BRICK_SIZE)
        )
        forearm.geoms.append(
            Geom("ee_brick", "box", (0.5 * sx, 0.5 * sy, 0.5 * sz), Pose(centre, np.eye(3)),
                 True, True, (0.65, 0.25, 0.2, 1.0))
        )  # fmt: skip
        ee = centre
    return ee


def arm_bodies(cfg: ArmConfig, base: Body) -> tuple[list[Body], ArmSpec]:
    """Add the arm to ``base`` (the arm base link is merged into it, the mount becomes the
    ``arm_mount`` site) and return the 4 moving arm bodies in depth-first order."""
    mount = Pose(np.array(C.ARM_MOUNT_POS, dtype=float), np.eye(3))
    base.sites["arm_mount"] = mount
    base_inertial, base_geom = _segment(
        "arm_base", C.ARM_MASS["base"], C.ARM_LINK_RADIUS["base"], C.ARM_BASE_HEIGHT
    )
    base.inertial = base.inertial + base_inertial.transformed(mount)
    base.geoms.append(dataclasses.replace(base_geom, pose=mount @ base_geom.pose))

    distal = C.ARM_FA_ROT_TO_EE
    proximal = C.ARM_FOREARM_LENGTH - C.ARM_FA_ROT_TO_EE  # EL_FLE -> FA_ROT (kept fixed)
    if cfg.forearm_length != C.ARM_FOREARM_LENGTH:
        distal = cfg.forearm_length - proximal
    forearm_mass = C.ARM_MASS["forearm"] * distal / C.ARM_FA_ROT_TO_EE

    segments = [
        # body,      joint,    axis,     parent offset along z,   mass, radius, length
        ("shoulder", "SH_ROT", (0, 0, 1), C.ARM_BASE_HEIGHT, C.ARM_MASS["shoulder"],
         C.ARM_LINK_RADIUS["shoulder"], C.ARM_SHOULDER_HEIGHT),
        ("upper_arm", "SH_FLE", (0, 1, 0), C.ARM_SHOULDER_HEIGHT, C.ARM_MASS["upper_arm"],
         C.ARM_LINK_RADIUS["upper_arm"], C.ARM_UPPER_LENGTH),
        ("elbow", "EL_FLE", (0, 1, 0), C.ARM_UPPER_LENGTH, C.ARM_MASS["elbow"],
         C.ARM_LINK_RADIUS["elbow"], proximal),
        ("forearm", "FA_ROT", (0, 0, 1), proximal, forearm_mass,
         C.ARM_LINK_RADIUS["forearm"], distal),
    ]  # fmt: skip
    bodies: list[Body] = []
    parent, first_offset = base.name, mount
    for k, (body_name, jname, axis, offset, mass, radius, length) in enumerate(segments):
        inertial, geom = _segment(body_name, mass, radius, length)
        pose = Pose(np.array([0.0, 0.0, offset]), np.eye(3))
        if k == 0:
            pose = first_offset @ pose
        bodies.append(Body(f"arm_{body_name}", parent, pose, _joint(jname, axis), inertial, [geom]))
        parent = f"arm_{body_name}"

    forearm = bodies[-1]
    flange = np.array([0.0, 0.0, distal])
    forearm.sites["arm_flange"] = Pose(flange, np.eye(3))
    ee = _attach_payload(forearm, flange, cfg.payload)
    forearm.sites["ee"] = Pose(np.asarray(ee, dtype=float), np.eye(3))

    spec = ArmSpec(
        config=cfg.name,
        joints=C.ARM_JOINTS,
        mount_body=base.name,
        mount_site="arm_mount",
        ee_site="ee",
        rest_q=C.ARM_REST_Q,
        description=cfg.description,
        base_link_inertial=base_inertial.transformed(mount),
    )
    return bodies, spec
