"""MuJoCo model of ALMA, emitted as MJCF from the ``RobotDescription``.

Simulation choices: explicit inertias (``inertiafromgeom=false``), a free joint on the
base, elliptic friction cones with ``impratio=10`` (pyramidal cones let the feet creep),
100 solver / 50 line-search iterations (fewer gave NaNs on rough ground),
``implicitfast`` integration so the leg PD's damping is implicit. Legs: position
actuators (kp 80, kd 2, +-80 Nm) whose ``ctrl`` is the joint target.
Arm: torque motors (+-40 Nm) driven by a controller in Python.

Robot geoms collide with the ground only (contype 1 / conaffinity 0 on the robot, the
reverse on the ground), so there is no self-collision.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol
from xml.sax.saxutils import quoteattr

import mujoco
import numpy as np

from lab.robot import constants as C
from lab.robot.description import Body, Geom, RobotDescription
from lab.robot.spatial import Pose

TIMESTEP = 0.005  # s; the policy runs every 4 physics steps (50 Hz)

# Named frames emitted as MuJoCo sites (the others stay in the description only).
PUBLIC_SITES = (*C.FOOT_FRAMES, "imu_link", "arm_mount", "arm_flange", "ee")
MOUNT_SENSOR_SITE = "arm_mount_sensor"
# A massless body welded at the end-effector: the app's hidden payload sets its mass at run
# time (``AlmaSim.set_payload``), in MuJoCo only, so that no model the controllers use knows it.
PAYLOAD_BODY = "payload"


class TerrainLike(Protocol):
    """What ``build_mujoco`` needs from a heightfield terrain (``lab.terrain.HeightField``)."""

    def mjcf_asset(self, name: str) -> str: ...

    def mjcf_geom(self, name: str, **attrs: str) -> str: ...

    def write_to_model(self, model: mujoco.MjModel, name: str) -> None: ...


@dataclass(frozen=True)
class SimOptions:
    timestep: float = TIMESTEP
    iterations: int = 100
    ls_iterations: int = 50
    impratio: float = 10.0
    # "pyramidal" would run the rough-terrain env 1.5x faster, but under PD the feet splay:
    # the heavy-arm robot creeps 5.3 cm and sinks 3 cm in 17 s (elliptic: 2.0 cm, 0 cm)
    cone: str = "elliptic"
    floor_friction: float = 1.0
    leg_kp: float = C.LEG_KP
    leg_kd: float = C.LEG_KD


def _f(values) -> str:
    return " ".join(f"{float(v):.12g}" for v in np.ravel(values))


def _pose_attrs(pose: Pose) -> str:
    return f'pos="{_f(pose.p)}" quat="{_f(pose.quat)}"'


def _geom_xml(g: Geom) -> str:
    if g.kind == "mesh":  # .dae visuals are for the browser; MuJoCo cannot read them
        return ""
    # Visual-only primitives are group 2 and take no part in contacts.
    contact = 'contype="1" conaffinity="0"' if g.collision else 'contype="0" conaffinity="0"'
    group = 0 if g.collision else 2
    return (
        f'<geom name={quoteattr(g.name)} type="{g.kind}" size="{_f(g.size)}" '
        f'{_pose_attrs(g.pose)} {contact} group="{group}" rgba="{_f(g.rgba)}"/>'
    )


def _inertial_xml(b: Body) -> str:
    I = b.inertial.I
    full = [I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]
    return (
        f'<inertial pos="{_f(b.inertial.com)}" mass="{b.inertial.mass:.12g}" '
        f'fullinertia="{_f(full)}"/>'
    )


def _body_xml(desc: RobotDescription, b: Body, indent: str) -> list[str]:
    lines = [f"{indent}<body name={quoteattr(b.name)} {_pose_attrs(b.pose)}>"]
    inner = indent + "  "
    if b.joint is None:
        lines.append(f'{inner}<freejoint name="root"/>')
    else:
        j = b.joint
        lines.append(
            f'{inner}<joint name={quoteattr(j.name)} axis="{_f(j.axis)}" '
            f'range="{j.lower:.12g} {j.upper:.12g}" armature="{j.armature:.12g}"/>'
        )
    lines.append(inner + _inertial_xml(b))
    for g in b.geoms:
        xml = _geom_xml(g)
        if xml:
            lines.append(inner + xml)
    for name, pose in b.sites.items():
        if name in PUBLIC_SITES:
            lines.append(f'{inner}<site name="{name}" {_pose_attrs(pose)} size="0.01"/>')
    if desc.arm is not None and desc.arm.ee_site in b.sites:
        ee = b.sites[desc.arm.ee_site]
        lines.append(f'{inner}<body name="{PAYLOAD_BODY}" {_pose_attrs(ee)}>')
        lines.append(f'{inner}  <inertial pos="0 0 0" mass="0" diaginertia="0 0 0"/>')
        lines.append(f"{inner}</body>")
    if desc.arm is not None and b.joint is not None and b.joint.name == desc.arm.joints[0]:
        # Force/torque sensor between the arm and the trunk, at the SH_ROT joint origin.
        lines.append(f'{inner}<site name="{MOUNT_SENSOR_SITE}" pos="0 0 0" size="0.01"/>')
    for child in desc.children(b.name):
        lines.extend(_body_xml(desc, child, inner))
    lines.append(f"{indent}</body>")
    return lines


def stand_qpos(desc: RobotDescription, base_height: float = C.SPAWN_BASE_HEIGHT) -> np.ndarray:
    """MuJoCo qpos of the nominal stance: base at ``base_height``, level; legs nominal; arm
    at its rest posture."""
    q = [0.0, 0.0, base_height, 1.0, 0.0, 0.0, 0.0]
    for leg in C.LEGS:
        q.extend(C.NOMINAL_LEG_Q[leg])
    if desc.arm is not None:
        q.extend(desc.arm.rest_q)
    return np.array(q)


def to_mjcf(
    desc: RobotDescription,
    terrain: TerrainLike | None = None,
    options: SimOptions | None = None,
) -> str:
    """MJCF text of ALMA on ``terrain`` (a flat plane when None)."""
    o = options or SimOptions()
    body_lines = _body_xml(desc, desc.root, "    ")
    ff = o.floor_friction
    if terrain is None:
        asset, ground = (
            "",
            f'<geom name="floor" type="plane" size="0 0 1" contype="0" conaffinity="1" '
            f'friction="{ff} 0.005 0.0001" rgba="0.55 0.6 0.55 1"/>',
        )
    else:
        asset = terrain.mjcf_asset("terrain")
        ground = terrain.mjcf_geom(
            "terrain",
            contype="0",
            conaffinity="1",
            friction=f"{ff} 0.005 0.0001",
            rgba="0.55 0.6 0.55 1",
        )
    act = []
    for j in desc.joints():
        if j.group == "leg":
            act.append(
                f'<position name="{j.name}" joint="{j.name}" kp="{o.leg_kp}" kv="{o.leg_kd}" '
                f'forcerange="{-j.effort} {j.effort}"/>'
            )
        else:
            act.append(
                f'<motor name="{j.name}" joint="{j.name}" ctrlrange="{-j.effort} {j.effort}"/>'
            )
    # The IMU accelerometer also makes MuJoCo run mj_rnePostConstraint every step, which
    # fills cfrc_ext (per-body contact forces: foot contacts, collisions).
    sensors = (
        '<accelerometer name="imu_acc" site="imu_link"/><gyro name="imu_gyro" site="imu_link"/>'
    )
    if desc.arm is not None:
        sensors += (
            f'<force name="arm_mount_force" site="{MOUNT_SENSOR_SITE}"/>'
            f'<torque name="arm_mount_torque" site="{MOUNT_SENSOR_SITE}"/>'
        )
    sensors = f"<sensor>{sensors}</sensor>"
    q0 = stand_qpos(desc)
    ctrl0 = [*q0[7 : 7 + len(C.LEG_JOINTS)], *([0.0] * len(desc.arm_joint_names))]
    return "\n".join(
        [
            f'<mujoco model="{desc.name}">',
            '  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>',
            f'  <option timestep="{o.timestep}" cone="{o.cone}" impratio="{o.impratio}" '
            f'iterations="{o.iterations}" ls_iterations="{o.ls_iterations}" '
            'integrator="implicitfast"/>',
            '  <default><geom condim="3" friction="1 0.005 0.0001"/></default>',
            f"  <asset>{asset}</asset>",
            "  <worldbody>",
            '    <light pos="0 0 5" dir="0 0 -1" directional="true"/>',
            f"    {ground}",
            *body_lines,
            "  </worldbody>",
            f"  <actuator>{''.join(act)}</actuator>",
            f"  {sensors}",
            f'  <keyframe><key name="stand" qpos="{_f(q0)}" ctrl="{_f(ctrl0)}"/></keyframe>',
            "</mujoco>",
        ]
    )


def build_mujoco(
    desc: RobotDescription,
    terrain: TerrainLike | None = None,
    options: SimOptions | None = None,
    extend: Callable[[mujoco.MjSpec], None] | None = None,
) -> mujoco.MjModel:
    """Compile the MuJoCo model of ``desc`` (on ``terrain``, else a flat plane); with
    ``extend``, through an ``MjSpec`` that it adds to first (objects of a task)."""
    xml = to_mjcf(desc, terrain, options)
    if extend is None:
        model = mujoco.MjModel.from_xml_string(xml)
    else:
        spec = mujoco.MjSpec.from_string(xml)
        extend(spec)
        model = spec.compile()
    if terrain is not None:
        terrain.write_to_model(model, "terrain")
    return model
