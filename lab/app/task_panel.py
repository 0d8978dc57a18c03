"""The Control tab's Task folder: pick a manipulation task (``lab.tasks``), set its objects'
masses, grasp and release, reset the task, or watch its Demo; the readout says how far
the task has got."""

from __future__ import annotations

from collections.abc import Callable

import viser

from lab.deploy.sim import AlmaSim
from lab.tasks import TASKS, TaskSpec
from lab.tasks.demo import DemoRunner
from lab.tasks.task import BOX_MASS_RANGE_KG, CART_DONE_M, CART_MASS_RANGE_KG, DOOR_OPEN_DEG


def task_figure(sim: AlmaSim, got: dict | None = None) -> str:
    """The task's figure against its goal (markdown); ``got``: ``sim.task.progress`` if
    already read."""
    task, name = sim.task, sim.task_spec.name
    got = task.progress(sim.data) if got is None else got
    if name == "door":
        fig = f"door open **{got['door_deg']:.0f} deg** of {DOOR_OPEN_DEG:.0f}"
        fig += " (latched)" if task.latched else ""
    elif name == "cart":
        fig = f"cart moved **{got['cart_m']:.2f} m** of {CART_DONE_M:.0f}"
    elif name == "carry":
        fig = "box **on the goal table**" if got["box_on_goal"] else "box not on the goal table"
    else:
        fig = "free reaching: no object"
    return fig


def progress_text(sim: AlmaSim, demo: DemoRunner | None) -> str:
    """The readout: the task's figure against its goal, the grasp, and the demo's state."""
    got, g = sim.task.progress(sim.data), sim.task.grasp
    fig = task_figure(sim, got)
    if g.held is not None:
        hand = f"holding `{g.held}` ({g.force_n:.0f} N of {g.break_n:.0f})"
    elif g.broke_at_n is not None:
        hand = f"grasp broke at {g.broke_at_n:.0f} N"
    else:
        hand = "hand open"
    state = " **done**" if got["done"] else ""
    if demo is not None:
        state += " (demo running)" if not demo.finished else " (demo finished)"
    return f"{fig}; {hand}{state}"


class TaskPanel:
    """Widgets of the Task folder; ``on_*`` queue the work in the sim thread
    (``on_option(name, on)``: set ``AlmaSim.interaction_aware`` or ``payload_known``)."""

    def __init__(
        self,
        gui: viser.GuiApi,
        on_task: Callable[[], None],
        on_grasp: Callable[[], None],
        on_release: Callable[[], None],
        on_demo: Callable[[], None],
        on_option: Callable[[str, bool], None],
    ) -> None:
        self.task = gui.add_dropdown("task", TASKS, initial_value="reach")
        lo, hi = CART_MASS_RANGE_KG
        self.cart_mass = gui.add_number("cart mass (kg)", 30.0, min=lo, max=hi, step=5.0)
        lo, hi = BOX_MASS_RANGE_KG
        self.box_mass = gui.add_number("box mass (kg)", 2.0, min=lo, max=hi, step=0.5)
        with gui.add_folder("hand", expand_by_default=True):
            grasp, release = gui.add_button("Grasp"), gui.add_button("Release")
        reset, demo = gui.add_button("Reset task"), gui.add_button("Demo")
        self.aware = gui.add_checkbox(
            "interaction-aware prediction", False,
            hint="add the held contact's wrench, as the wrist reads it, to the wrench "
            "prediction the policy sees (off: the paper's prediction, free space only)",
        )  # fmt: skip
        self.known = gui.add_checkbox(
            "payload known to the arm", False,
            hint="a carried box's mass enters the arm controller's model and the wrench "
            "prediction (taken at the next grasp)",
        )  # fmt: skip
        self.aware.on_update(lambda _: on_option("interaction_aware", bool(self.aware.value)))
        self.known.on_update(lambda _: on_option("payload_known", bool(self.known.value)))
        self.text = gui.add_markdown("free reaching: no object")
        self.task.on_update(lambda _: on_task())
        reset.on_click(lambda _: on_task())
        grasp.on_click(lambda _: on_grasp())
        release.on_click(lambda _: on_release())
        demo.on_click(lambda _: on_demo())
        self.demos: list[DemoRunner] = []  # a running demo: one per robot (compare mode: two)

    @property
    def demo(self) -> DemoRunner | None:
        """The first robot's demo, if one was started."""
        return self.demos[0] if self.demos else None

    def spec(self) -> TaskSpec:
        """The task and masses shown (``ValueError`` for a mass out of its range)."""
        return TaskSpec(str(self.task.value), float(self.cart_mass.value),
                        float(self.box_mass.value))  # fmt: skip

    def tick(self, sims: list[AlmaSim]) -> None:
        """After the loop's steps: advance each robot's running demo."""
        for demo, sim in zip(self.demos, sims, strict=False):
            if not demo.finished:
                demo.tick(sim)
