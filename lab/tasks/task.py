"""A manipulation task: which objects stand in the scene, where, and how far the task has got.

The robot spawns at the origin facing +x. The objects stand ahead of it:

- ``reach``: none (the free-space reaching of the app's default);
- ``door``: the door 1.3 m ahead and 0.7 m to the right, closed across the x axis, its
  lever 1.0 m up at its left edge, its hinge at the right, so that the leaf swings open
  towards the robot's right of the robot; done when the panel is open ``DOOR_OPEN_DEG``;
- ``cart``: the cart 1.2 m ahead, its handle bar 0.9 m up towards the robot; done when it
  has rolled ``CART_DONE_M`` from where it stood;
- ``carry``: two tables 1.0 m ahead (their near edges 0.75 m), 0.6 m to the left and to
  the right, the box on the left one's spot (``objects.box_spot``); done when it rests on
  the right one and is let go: its centre over the top at least ``BOX_HALF_M[0] / 2`` in
  from every edge (it overhangs by at most a quarter of its side), at the table's height.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from lab.tasks.grasp import Grasp, add_grasps
from lab.tasks.objects import (
    BOX_HALF_M,
    DOOR_RANGE_RAD,
    LATCH_OPEN_RAD,
    TABLE_HALF_M,
    TABLE_TOP_M,
    At,
    add_carry,
    add_cart,
    add_door,
)

TASKS = ("reach", "door", "cart", "carry")
DOOR_OPEN_DEG = 60.0
CART_DONE_M = 3.0
CART_MASS_RANGE_KG = (10.0, 80.0)
BOX_MASS_RANGE_KG = (0.0, 5.0)
DOOR_AT = At(1.3, -0.7, math.pi)
CART_AT = At(1.2, 0.0, math.pi)
TABLES_AT = (At(1.0, 0.6, math.pi), At(1.0, -0.6, math.pi))


@dataclass(frozen=True)
class TaskSpec:
    """A task and its objects' parameters; ``ValueError`` for one out of range."""

    name: str = "reach"
    cart_mass_kg: float = 30.0
    box_mass_kg: float = 2.0

    def __post_init__(self) -> None:
        if self.name not in TASKS:
            raise ValueError(f"unknown task {self.name!r}; valid: {list(TASKS)}")
        for what, v, (lo, hi) in (("cart mass", self.cart_mass_kg, CART_MASS_RANGE_KG),
                                  ("box mass", self.box_mass_kg, BOX_MASS_RANGE_KG)):  # fmt: skip
            if not (math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"{what} must be in [{lo:g}, {hi:g}] kg; got {v!r}")

    def extend(self, spec: mujoco.MjSpec) -> None:
        """Add the task's objects and their grasps (``lab.tasks.grasp``, from the body of
        the ``ee`` site) to ``spec``."""
        if self.name == "door":
            add_door(spec, DOOR_AT)
        elif self.name == "cart":
            add_cart(spec, CART_AT, self.cart_mass_kg)
        elif self.name == "carry":
            add_carry(spec, *TABLES_AT, self.box_mass_kg)
        add_grasps(spec, spec.site("ee").parent.name)


class TaskState:
    """A built task's run-time part: the grasp, the door's latch, and the progress."""

    def __init__(self, spec: TaskSpec, model: mujoco.MjModel, data: mujoco.MjData,
                 ee_site: int) -> None:  # fmt: skip
        self.spec, self.model = spec, model
        self.grasp = Grasp(model, ee_site)
        self._door = self._lever = self._free = -1
        if spec.name == "door":
            self._door = model.joint("door_hinge").id
            self._lever = model.joint("door_lever").id
        elif spec.name in ("cart", "carry"):
            self._free = model.joint(f"{'cart' if spec.name == 'cart' else 'box'}_free").id
        self.start_xy = self._object_xy(data)

    def _q(self, data: mujoco.MjData, joint: int) -> float:
        return float(data.qpos[self.model.jnt_qposadr[joint]])

    def _object_xy(self, data: mujoco.MjData) -> np.ndarray:
        if self._free < 0:
            return np.zeros(2)
        a = self.model.jnt_qposadr[self._free]
        return data.qpos[a : a + 2].copy()

    def held_mass_kg(self) -> float:
        """The mass of the object held when the hand carries it (the box), 0 for one the
        ground or a hinge carries (the cart on its wheels, the door) or none: what a known
        payload adds to the hand."""
        g = self.grasp.held
        if g is None or self._free < 0 or self.spec.name != "carry":
            return 0.0
        return float(self.model.body_subtreemass[self.model.jnt_bodyid[self._free]])

    @property
    def latched(self) -> bool:
        return self._door >= 0 and self.model.jnt_range[self._door, 1] == 0.0

    def update(self, data: mujoco.MjData) -> bool:
        """After a physics step: the latch holds a closed door while the lever is not
        turned ``LATCH_OPEN_RAD``; the grasp's force is read. Whether the grasp broke."""
        if self._door >= 0:
            hold = self._q(data, self._lever) < LATCH_OPEN_RAD and self._q(data, self._door) < 0.02
            self.model.jnt_range[self._door, 1] = 0.0 if hold else DOOR_RANGE_RAD
        return self.grasp.update(data)

    def progress(self, data: mujoco.MjData) -> dict:
        """The task's figure and whether it is done: the door's angle (deg), the cart's
        distance from its start (m), or whether the box rests on the goal table."""
        name = self.spec.name
        if name == "door":
            deg = math.degrees(self._q(data, self._door))
            return {"door_deg": deg, "done": deg >= DOOR_OPEN_DEG}
        if name == "cart":
            d = float(np.linalg.norm(self._object_xy(data) - self.start_xy))
            return {"cart_m": d, "done": d >= CART_DONE_M}
        if name == "carry":
            a = self.model.jnt_qposadr[self._free]
            p = data.qpos[a : a + 3]
            goal = TABLES_AT[1]
            margin = TABLE_HALF_M - BOX_HALF_M[0] / 2
            on = (abs(p[0] - goal.x) < margin and abs(p[1] - goal.y) < margin
                  and abs(p[2] - (TABLE_TOP_M + BOX_HALF_M[2])) < 0.03)  # fmt: skip
            return {"box_on_goal": bool(on), "done": bool(on) and self.grasp.held is None}
        return {"done": False}
