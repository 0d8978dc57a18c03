"""The one ALMA description: a tree of rigid bodies, revolute joints, geoms and named frames.

Everything that simulates, plans or draws ALMA is generated from a ``RobotDescription``:
``lab.robot.mujoco_model`` (MJCF -> ``mujoco.MjModel``), ``lab.robot.pinocchio_model``
(``pinocchio.Model``), ``lab.robot.casadi_kinematics`` (arm forward kinematics) and
``lab.robot.meshes`` (browser visuals). Bodies are stored in depth-first order, and both
MuJoCo and Pinocchio number their joints in that order, so the generalized coordinates of
the two models line up joint by joint (the floating base differs; see ``conventions``).

Frames: each body's pose is given in its parent body's frame; a revolute joint sits at the
body origin with its axis in the body frame (the MJCF/URDF convention). The root body is
ANYmal's ``base`` (geometric centre of the trunk), attached to the world by a free joint.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from lab.robot.spatial import Inertial, Pose

GeomKind = Literal["box", "sphere", "capsule", "cylinder", "mesh"]
JointGroup = Literal["leg", "arm"]


@dataclass(frozen=True)
class Geom:
    """A shape attached to a body.

    ``size`` follows MuJoCo: box -> half extents (3,), sphere -> (radius,), capsule and
    cylinder -> (radius, half_length) along the geom's local z. ``mesh_file`` is an absolute
    path of a visual mesh (Collada ``.dae``), used by the browser only.
    """

    name: str
    kind: GeomKind
    size: tuple[float, ...]
    pose: Pose
    collision: bool
    visual: bool
    rgba: tuple[float, float, float, float] = (0.6, 0.6, 0.6, 1.0)
    mesh_file: str | None = None
    mesh_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class Joint:
    """A revolute joint at the origin of its body; ``axis`` (3,) is a unit vector in the
    body frame; positive rotation follows the right-hand rule about it."""

    name: str
    axis: np.ndarray
    lower: float
    upper: float
    effort: float
    velocity: float
    group: JointGroup
    armature: float = 0.0


@dataclass
class Body:
    name: str
    parent: str | None
    pose: Pose  # body frame expressed in the parent body's frame
    joint: Joint | None  # None only for the floating root
    inertial: Inertial
    geoms: list[Geom] = field(default_factory=list)
    sites: dict[str, Pose] = field(default_factory=dict)  # named frames in this body


@dataclass(frozen=True)
class ArmSpec:
    """What the arm configuration added: joint names, the mount frame on the base, the tool
    point (``ee_site``) and the payload summary, for the controllers and the GUI."""

    config: str
    joints: tuple[str, ...]
    mount_body: str
    mount_site: str
    ee_site: str
    rest_q: tuple[float, ...]
    description: str
    # The arm's base link, rigidly part of the trunk (inertia in the base frame). Its weight
    # reaches the trunk without passing through an arm joint; wrench prediction adds it.
    base_link_inertial: Inertial


@dataclass
class RobotDescription:
    """ALMA as a body tree (depth-first order). Build it with ``lab.robot.build_alma``."""

    name: str
    arm_config: str
    bodies: list[Body]
    arm: ArmSpec | None

    # -- lookup ---------------------------------------------------------------------------
    def body(self, name: str) -> Body:
        for b in self.bodies:
            if b.name == name:
                return b
        raise KeyError(f"no body {name!r}; bodies: {[b.name for b in self.bodies]}")

    @property
    def root(self) -> Body:
        return self.bodies[0]

    def joints(self) -> Iterator[Joint]:
        for b in self.bodies:
            if b.joint is not None:
                yield b.joint

    @property
    def joint_names(self) -> tuple[str, ...]:
        """All actuated joints in model order (legs first, then the arm)."""
        return tuple(j.name for j in self.joints())

    @property
    def leg_joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints() if j.group == "leg")

    @property
    def arm_joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints() if j.group == "arm")

    def site(self, name: str) -> tuple[Body, Pose]:
        for b in self.bodies:
            if name in b.sites:
                return b, b.sites[name]
        raise KeyError(f"no site {name!r}; sites: {[s for b in self.bodies for s in b.sites]}")

    @property
    def total_mass(self) -> float:
        return float(sum(b.inertial.mass for b in self.bodies))

    def children(self, name: str) -> list[Body]:
        return [b for b in self.bodies if b.parent == name]

    def validate(self) -> None:
        """Structural checks: depth-first order, unique names, positive-definite inertias."""
        seen: set[str] = set()
        for i, b in enumerate(self.bodies):
            if b.name in seen:
                raise ValueError(f"duplicate body name {b.name!r}")
            if i == 0:
                if b.parent is not None or b.joint is not None:
                    raise ValueError("the first body must be the floating root")
            elif b.parent not in seen:
                raise ValueError(f"body {b.name!r} appears before its parent {b.parent!r}")
            elif b.joint is None:
                raise ValueError(f"non-root body {b.name!r} has no joint (merge fixed links)")
            seen.add(b.name)
            if b.inertial.mass > 0.0:
                eig = np.linalg.eigvalsh(b.inertial.I)
                if eig.min() <= 0.0:
                    raise ValueError(f"inertia of {b.name!r} is not positive definite: {eig}")
