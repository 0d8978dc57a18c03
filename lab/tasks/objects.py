"""The manipulation tasks' objects, added to ALMA's MuJoCo model through ``MjSpec``.

Every object is placed in a frame ``(x, y, yaw)`` on the ground (``at``), its x axis facing
the robot, and carries a grip site (``<name>_grip``) the end-effector can grasp
(``lab.tasks.grasp``). Handles (``_handle``) do not collide with the robot (their
``conaffinity`` is 0, as the robot's is), so the end-effector can reach the grip point
itself. The robot's model gives its bodies' inertias explicitly; the
objects' come from their geoms (``inertiafromgeom`` auto, which leaves the robot's as
they are), and MuJoCo pads the ``stand`` keyframe with the added joints' reference
positions. Object geoms collide with the ground, with each other and with the
robot (``contype = conaffinity = 1``; the robot's geoms have ``contype`` 1).

- **Door** (``add_door``): a frame of two posts and a lintel; a 0.9 x 1.9 m panel of
  ``DOOR_MASS_KG`` on a vertical hinge at its edge at local y = +0.45 m, opening
  towards the robot, with viscous damping ``DOOR_DAMPING`` and a closing spring
  ``DOOR_SPRING`` (Nm/rad, rest at closed); a lever handle near the other edge, 1.0 m up,
  turning down about the panel's normal by up to 1 rad against its own return spring. The
  latch (``latched``) holds the panel closed while the lever is turned less than
  ``LATCH_OPEN_RAD``.
- **Cart** (``add_cart``): a 0.8 x 0.6 x 0.4 m body of a given mass on a free joint,
  resting on four caster spheres whose contact friction ``ROLLING_RESISTANCE`` (their
  geoms' ``priority`` makes it win over the ground's) is the coefficient of rolling
  resistance: the force to roll it is about that times its weight. Its handle is a bar
  across its near end, 0.9 m up.
- **Carry** (``add_carry``): two tables (solid blocks, top 0.6 m up), the box (0.24 x 0.24
  x 0.16 m, of a given mass, on a free joint, a handle bar 7 cm over its top) resting on
  the first at its **spot** (``box_spot``): ``BOX_INSET_M`` in from the edge that faces
  the robot. The task is to put it on the second. A table is a solid block, so the
  robot's trunk and front legs stop about 0.4 m short of its edge; the spot keeps the
  heavy arm from lifting the box at full stretch, where its holding torque alone is
  close to the plan's bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

DOOR_MASS_KG = 15.0
DOOR_DAMPING = 4.0  # Nm s/rad
DOOR_SPRING = 6.0  # Nm/rad
DOOR_RANGE_RAD = 1.8
LEVER_RANGE_RAD = 1.0
LATCH_OPEN_RAD = 0.5
ROLLING_RESISTANCE = 0.03
TABLE_TOP_M = 0.6
TABLE_HALF_M = 0.25  # half the table top's side
BOX_HALF_M = (0.12, 0.12, 0.08)
BOX_HANDLE_M = 0.07  # the box's handle bar above its top
BOX_INSET_M = 0.13  # the box's spot: its centre this far in from the table's near edge
OBJECT_RGBA = (0.62, 0.45, 0.3, 1.0)


@dataclass(frozen=True)
class At:
    """Where an object stands: ``(x, y)`` on the ground (m) and ``yaw`` (rad), its local x
    axis pointing towards the robot."""

    x: float
    y: float
    yaw: float = 0.0

    def quat(self) -> list[float]:
        return [math.cos(self.yaw / 2), 0.0, 0.0, math.sin(self.yaw / 2)]

    def world(self, p_local: np.ndarray) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        x, y, z = p_local
        return np.array([self.x + c * x - s * y, self.y + s * x + c * y, z])


def _geom(body, name: str, kind, size, pos=(0.0, 0.0, 0.0), rgba=OBJECT_RGBA, **kw):
    g = body.add_geom(name=name, type=kind, size=list(size), pos=list(pos), rgba=list(rgba))
    g.contype, g.conaffinity = 1, 1
    for k, v in kw.items():
        setattr(g, k, v)
    return g


HANDLE_RGBA = (0.85, 0.75, 0.2, 1.0)


def _handle(body, name: str, size, pos, quat, mass: float):
    """A handle bar (a capsule) that the robot passes through: ``conaffinity`` 0."""
    g = _geom(body, name, mujoco.mjtGeom.mjGEOM_CAPSULE, size, pos, HANDLE_RGBA, mass=mass,
              quat=quat)  # fmt: skip
    g.conaffinity = 0
    return g


def _inertia_from_geoms(spec: mujoco.MjSpec) -> None:
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_AUTO


def add_door(spec: mujoco.MjSpec, at: At) -> None:
    """The door of the module docstring, its closed panel in the plane x = 0 of ``at``."""
    _inertia_from_geoms(spec)
    frame = spec.worldbody.add_body(name="door_frame", pos=[at.x, at.y, 0.0], quat=at.quat())
    box = mujoco.mjtGeom.mjGEOM_BOX
    for side, y in (("left", 0.5), ("right", -0.5)):
        _geom(frame, f"door_post_{side}", box, (0.04, 0.04, 1.0), (0.0, y, 1.0))
    _geom(frame, "door_lintel", box, (0.04, 0.54, 0.04), (0.0, 0.0, 2.04))
    panel = frame.add_body(name="door_panel", pos=[0.0, 0.45, 0.0])
    panel.add_joint(name="door_hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0.0, 0.0, 1.0],
                    range=[0.0, DOOR_RANGE_RAD], damping=DOOR_DAMPING,
                    stiffness=DOOR_SPRING)  # fmt: skip
    _geom(panel, "door_leaf", box, (0.02, 0.45, 0.95), (0.0, -0.45, 0.98), mass=DOOR_MASS_KG)
    lever = panel.add_body(name="door_lever", pos=[0.06, -0.82, 1.0])
    lever.add_joint(name="door_lever", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[-1.0, 0.0, 0.0],
                    range=[0.0, LEVER_RANGE_RAD], damping=0.05, stiffness=1.5)  # fmt: skip
    _handle(lever, "door_lever_bar", (0.012, 0.06), (0.0, 0.06, 0.0),
            [math.sqrt(0.5), -math.sqrt(0.5), 0.0, 0.0], 0.3)  # fmt: skip
    lever.add_site(name="door_grip", pos=[0.0, 0.1, 0.0], size=[0.015] * 3)
    spec.add_exclude(bodyname1="door_frame", bodyname2="door_panel")  # the leaf in its frame


def add_cart(spec: mujoco.MjSpec, at: At, mass_kg: float) -> None:
    """The cart of the module docstring, its handle bar at local x = 0."""
    _inertia_from_geoms(spec)
    pos = at.world(np.array([-0.45, 0.0, 0.1]))
    body = spec.worldbody.add_body(name="cart", pos=pos.tolist(), quat=at.quat())
    body.add_freejoint(name="cart_free")
    box = mujoco.mjtGeom.mjGEOM_BOX
    sphere = mujoco.mjtGeom.mjGEOM_SPHERE
    _geom(body, "cart_body", box, (0.4, 0.3, 0.2), (0.0, 0.0, 0.3), mass=mass_kg)
    for i, (x, y) in enumerate(((0.32, 0.22), (0.32, -0.22), (-0.32, 0.22), (-0.32, -0.22))):
        _geom(body, f"cart_caster_{i}", sphere, (0.05,), (x, y, -0.05), mass=0.2,
              priority=1, friction=[ROLLING_RESISTANCE, 0.0, 0.0])  # fmt: skip
    _handle(body, "cart_handle_bar", (0.015, 0.25), (0.45, 0.0, 0.8),
            [math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0], 0.5)  # fmt: skip
    for side, y in (("l", 0.25), ("r", -0.25)):
        _geom(body, f"cart_handle_post_{side}", box, (0.02, 0.015, 0.15), (0.42, y, 0.65),
              mass=0.2)  # fmt: skip
    body.add_site(name="cart_grip", pos=[0.45, 0.0, 0.8], size=[0.015] * 3)


def box_spot(table: At) -> np.ndarray:
    """The box's spot on ``table`` (world ``[x, y, z]``, z the table top): its centre
    ``BOX_INSET_M`` in from the edge that faces the robot (local +x)."""
    return table.world(np.array([TABLE_HALF_M - BOX_INSET_M, 0.0, TABLE_TOP_M]))


def add_carry(spec: mujoco.MjSpec, start: At, goal: At, mass_kg: float) -> None:
    """The two tables and the box (on ``start``'s spot) of the module docstring."""
    _inertia_from_geoms(spec)
    box = mujoco.mjtGeom.mjGEOM_BOX
    h, t = TABLE_TOP_M / 2, TABLE_HALF_M
    for name, at in (("table_start", start), ("table_goal", goal)):
        tb = spec.worldbody.add_body(name=name, pos=[at.x, at.y, 0.0], quat=at.quat())
        _geom(tb, f"{name}_block", box, (t, t, h), (0.0, 0.0, h), rgba=(0.5, 0.5, 0.55, 1.0))
    at = box_spot(start) + np.array([0.0, 0.0, BOX_HALF_M[2]])
    b = spec.worldbody.add_body(name="box", pos=at.tolist(), quat=start.quat())
    b.add_freejoint(name="box_free")
    _geom(b, "box_shell", box, BOX_HALF_M, mass=max(mass_kg, 0.05))
    top = BOX_HALF_M[2] + BOX_HANDLE_M
    _handle(b, "box_handle_bar", (0.012, 0.06), (0.0, 0.0, top),
            [math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0], 0.05)  # fmt: skip
    b.add_site(name="box_grip", pos=[0.0, 0.0, top], size=[0.015] * 3)
