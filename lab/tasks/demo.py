"""Each task done by itself: a scripted sequence of end-effector targets, grasps and
releases, run on the deployed loop (``AlmaSim``) in the app's Demo or headless.

A script is a list of ``Move``: the target ``to(sim)`` (world, computed when the move
starts, from where the objects are then), held ``hold_s`` seconds, then the ``action``
("grasp", "release" or none). A grasp that is refused (the end-effector too far from the
handle) is retried after each further ``RETRY_S`` of holding, up to ``RETRIES`` times.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from lab.deploy.sim import AlmaSim
from lab.tasks.objects import BOX_HALF_M, BOX_HANDLE_M, box_spot
from lab.tasks.task import CART_DONE_M, DOOR_AT, TABLES_AT

RETRY_S = 0.5
RETRIES = 6


@dataclass(frozen=True)
class Move:
    to: Callable[[AlmaSim], np.ndarray]
    hold_s: float
    action: str | None = None


def _site(name: str, offset=(0.0, 0.0, 0.0)) -> Callable[[AlmaSim], np.ndarray]:
    def at(sim: AlmaSim) -> np.ndarray:
        return sim.data.site_xpos[sim.model.site(name).id] + np.asarray(offset)

    return at


def _fixed(p) -> Callable[[AlmaSim], np.ndarray]:
    return lambda sim: np.asarray(p, dtype=float)


def _ee(offset) -> Callable[[AlmaSim], np.ndarray]:
    return lambda sim: sim.ee_w + np.asarray(offset)


def carry_script() -> list[Move]:
    start, goal = (box_spot(table) for table in TABLES_AT)
    top = start[2] + 2 * BOX_HALF_M[2] + BOX_HANDLE_M  # the grip with the box on a table
    return [
        Move(_site("box_grip", (0.0, 0.0, 0.15)), 3.0),
        Move(_site("box_grip"), 2.0, "grasp"),
        Move(_site("box_grip", (0.0, 0.0, 0.25)), 2.5),
        # half-way first: the whole 1.2-m jump at once swings the box through the grasp limit
        Move(_fixed(((start[0] + goal[0]) / 2, (start[1] + goal[1]) / 2, top + 0.25)), 2.5),
        Move(_fixed((goal[0], goal[1], top + 0.2)), 2.5),
        Move(_fixed((goal[0], goal[1], top + 0.05)), 2.5),
        Move(_fixed((goal[0], goal[1], top - 0.01)), 2.0, "release"),
        Move(_fixed((goal[0], goal[1], top + 0.2)), 2.0),
    ]


def cart_script() -> list[Move]:
    back = CART_DONE_M + 0.4
    return [
        Move(_site("cart_grip", (0.1, 0.0, 0.05)), 3.0),
        Move(_site("cart_grip"), 2.0, "grasp"),
        *[Move(_ee((-0.5, 0.0, 0.0)), 1.0) for _ in range(math.ceil(back / 0.5) * 2)],
    ]


DOOR_ARC_DEG = 125  # how far along the arc the pull aims at the end (the leaf lags it)


def door_script() -> list[Move]:
    """Grasp the lever, turn it down, then pull the handle along the panel's arc about
    the hinge (``DOOR_AT``: the leaf swings towards the robot, at -x), 5 degrees a second
    up to ``DOOR_ARC_DEG``; the script ends as soon as the door is open."""
    hinge = DOOR_AT.world(np.array([0.0, 0.45, 0.0]))
    radius = 0.82

    def arc(deg: float) -> Callable[[AlmaSim], np.ndarray]:
        a = math.radians(deg)
        return lambda sim: np.array([hinge[0] - radius * math.sin(a),
                                     hinge[1] + radius * math.cos(a), sim.ee_w[2]])  # fmt: skip

    return [
        Move(_site("door_grip", (-0.1, 0.0, 0.05)), 3.0),
        Move(_site("door_grip"), 2.0, "grasp"),
        Move(_ee((0.0, 0.0, -0.1)), 1.5),  # the lever turned down
        *[Move(arc(deg), 1.0) for deg in range(5, DOOR_ARC_DEG + 1, 5)],
    ]


SCRIPTS = {"carry": carry_script, "cart": cart_script, "door": door_script}


@dataclass
class DemoResult:
    done: bool
    seconds: float  # sim time from the start to done (or to the script's end)
    falls: int
    progress: dict


class DemoRunner:
    """The script of a task, advanced by ``tick`` after each stretch of stepping (the
    app's loop, or ``run_demo``): a move's target is set when it starts, its action taken
    once it has been held ``hold_s`` of sim time. ``finished`` once the task is done or
    the script has run out."""

    def __init__(self, sim: AlmaSim) -> None:
        name = sim.task_spec.name
        if name not in SCRIPTS:
            raise ValueError(f"task {name!r} has no demo; demos: {list(SCRIPTS)}")
        self.moves = SCRIPTS[name]()
        self.t0, self.falls0 = sim.time, len(sim.falls)
        self.k, self.retries, self.finished = -1, 0, False
        self._due = sim.time
        self._next(sim)

    def _next(self, sim: AlmaSim) -> None:
        self.k += 1
        if self.k >= len(self.moves) or sim.task.progress(sim.data)["done"]:
            self.finished = True
            return
        move = self.moves[self.k]
        sim.set_target(move.to(sim))
        self._due = sim.time + move.hold_s

    def tick(self, sim: AlmaSim) -> None:
        if self.finished or sim.time < self._due - 1e-9:
            return
        action = self.moves[self.k].action
        if action == "grasp":
            try:
                sim.grasp()
            except ValueError:
                if self.retries < RETRIES:  # held on a while: the hand may still get there
                    self.retries += 1
                    self._due = sim.time + RETRY_S
                    return
        elif action == "release":
            sim.release()
        self.retries = 0
        self._next(sim)

    def result(self, sim: AlmaSim) -> DemoResult:
        got = sim.task.progress(sim.data)
        return DemoResult(bool(got["done"]), sim.time - self.t0, len(sim.falls) - self.falls0, got)


def run_demo(sim: AlmaSim, on_tick: Callable[[AlmaSim], None] | None = None) -> DemoResult:
    """Run the script of ``sim``'s task from where the robot is (``ValueError`` for the
    free reaching task, which has none), headless, until it is finished."""
    runner = DemoRunner(sim)
    while not runner.finished:
        sim.step(sim.mpc_every)
        runner.tick(sim)
        if on_tick is not None:
            on_tick(sim)
    return runner.result(sim)
