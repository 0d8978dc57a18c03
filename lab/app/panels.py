"""GUI panels of the viewer, one class per folder or tab: its widgets, the values in
force, and the readouts it shows.

A number box given text it cannot parse ("abc", "NaN", "") sends nothing, and the page
puts the value in force back into it (``lab.app.number_boxes``); "1e9" arrives as "19"
(the box drops the "e"), "-5" or "400" arrive and are clamped to the slider's range
(``in_range``). Each folder says, under its sliders, the values in force. A panel takes
callbacks and calls them from viser's threads: the viewer queues them for its sim loop.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import viser

from lab.app.drawing import (
    ARROW_SCALE,
    DECODED_COLOR,
    HORIZON_COLORS,
    MEASURED_COLOR,
    TORQUE_COLORS,
    legend_html,
)
from lab.deploy.sim import AlmaSim
from lab.wrench import HORIZONS_S

Callback = Callable[[], None]


def in_range(h) -> float:
    """``h.value`` clamped to the slider's [min, max] (the server can see a typed value
    before the browser clamps it); a non-finite value reads as the minimum."""
    v = float(h.value)
    return float(np.clip(v, h.min, h.max)) if np.isfinite(v) else float(h.min)


class BasePanel:
    """The Base folder: a manual base command that overrides the MPC's, the terrain and
    the reset button."""

    def __init__(self, gui: viser.GuiApi, scenes: list[str], scene: str, on_command: Callback,
                 on_scene: Callable[[str], None], on_reset: Callback) -> None:  # fmt: skip
        self.manual = gui.add_checkbox("manual command (overrides the MPC)", False)
        self.v_x = gui.add_slider("v_x (m/s)", -0.5, 0.5, 0.05, 0.0)
        self.v_y = gui.add_slider("v_y (m/s)", -0.5, 0.5, 0.05, 0.0)
        self.w_z = gui.add_slider("w_z (rad/s)", -0.5, 0.5, 0.05, 0.0)
        self.text = gui.add_markdown(self.describe())
        for h in (self.manual, self.v_x, self.v_y, self.w_z):
            h.on_update(lambda _: on_command())
        self.scene_dd = gui.add_dropdown("terrain", scenes, initial_value=scene)
        self.scene_dd.on_update(lambda _: on_scene(str(self.scene_dd.value)))
        gui.add_button("Reset").on_click(lambda _: on_reset())

    def command(self) -> np.ndarray | None:
        """(v_x, v_y, w_z) when the manual command is on, else None (the MPC's)."""
        if not self.manual.value:
            return None
        return np.array([in_range(h) for h in (self.v_x, self.v_y, self.w_z)])

    def describe(self) -> str:
        c = self.command()
        if c is None:
            return "in force: the MPC's base command"
        return f"in force: v_x **{c[0]:.2f}** m/s, v_y **{c[1]:.2f}** m/s, w_z **{c[2]:.2f}** rad/s"


class PushPanel:
    """The Push folder: a force on the base, its direction in the base frame, how long it
    acts and how far ahead the wrench observation announces it."""

    def __init__(self, gui: viser.GuiApi, on_edit: Callback, on_push: Callback) -> None:
        self.force = gui.add_slider("force (N)", 0.0, 300.0, 10.0, 100.0)
        self.direction = gui.add_slider("direction (deg, base frame)", -180.0, 180.0, 5.0, 90.0)
        self.duration = gui.add_slider("duration (s)", 0.1, 3.0, 0.1, 1.0)
        self.announce = gui.add_slider("announced ahead (s)", 0.0, 1.0, 0.1, 1.0)
        self.text = gui.add_markdown(self.describe())
        for h in (self.force, self.direction, self.duration, self.announce):
            h.on_update(lambda _: on_edit())
        gui.add_button("Push").on_click(lambda _: on_push())

    def force_b(self) -> np.ndarray:
        """The push force in the base frame (N, (3,)): horizontal, toward ``direction``."""
        a = math.radians(in_range(self.direction))
        return np.array([math.cos(a), math.sin(a), 0.0]) * in_range(self.force)

    def describe(self) -> str:
        f, d = in_range(self.force), in_range(self.direction)
        dur, ann = in_range(self.duration), in_range(self.announce)
        return (
            f"in force: **{f:.0f} N** toward **{d:.0f}°** for **{dur:.1f} s**, "
            f"announced **{ann:.1f} s** ahead"
        )


class ComparePanel:
    """The Compare folder: a second robot with another variant, and the two robots'
    figures side by side (``lab.app.compare``)."""

    def __init__(self, gui: viser.GuiApi, names: list[str], policy: str | None,
                 on_change: Callback) -> None:  # fmt: skip
        first = policy or ("no_wrench" if "no_wrench" in names else names[0])
        self.on = gui.add_checkbox(
            "second robot", policy is not None,
            hint="a second robot 3 m to the left with the variant below; switching it on "
            "resets both, then every drag, push, payload and occlusion acts on both",
        )  # fmt: skip
        self.policy = gui.add_dropdown("its variant", names, initial_value=first)
        self.table = gui.add_markdown("compare mode off")
        for h in (self.on, self.policy):
            h.on_update(lambda _: on_change())

    def wanted(self) -> str | None:
        """The twin's policy while the second robot is asked for, else None."""
        return str(self.policy.value) if self.on.value else None


class WrenchPanel:
    """The Wrench tab: the arrows' legend and scales, the per-horizon occlusion of the
    wrench observation, and the feet's contact forces."""

    def __init__(self, gui: viser.GuiApi, on_occlusion: Callback) -> None:
        gui.add_markdown("Arrows above the base (half a metre over its origin):")
        self.legend = gui.add_html(
            legend_html(
                [
                    (tuple(HORIZON_COLORS), "predicted force at t+0 ... t+0.8 s"),
                    (tuple(TORQUE_COLORS), "predicted torque (right-hand axis)"),
                    ((MEASURED_COLOR,), "measured arm force at the mount (MuJoCo)"),
                    ((DECODED_COLOR,), "a student's decoded external force: its estimate "
                     "from proprioception and the scan alone"),
                ]
            )
        )  # fmt: skip
        self.show_wrench = gui.add_checkbox("show wrench arrows", True)
        self.f_scale = gui.add_slider("force scale (m/N)", 0.001, 0.02, 0.001, ARROW_SCALE)
        self.t_scale = gui.add_slider("torque scale (m/Nm)", 0.001, 0.02, 0.001, ARROW_SCALE)
        self.occ = [gui.add_checkbox(f"occlude t+{h:.1f} s", False) for h in HORIZONS_S]
        for h in self.occ:
            h.on_update(lambda _: on_occlusion())
        self.show_contacts = gui.add_checkbox("show contact forces", False)

    def scales(self) -> tuple[float, float]:
        """The arrows' force (m/N) and torque (m/Nm) scales."""
        return in_range(self.f_scale), in_range(self.t_scale)

    def occlusion(self) -> np.ndarray:
        """(N_HORIZONS,) bool: the horizons hidden from the policy."""
        return np.array([bool(h.value) for h in self.occ])


class SimPanel:
    """The Sim tab: pause, one-frame step, speed, the camera, and the loop's readouts
    (real-time factor, timings, falls)."""

    def __init__(self, gui: viser.GuiApi, on_step: Callback) -> None:
        self.pause = gui.add_checkbox("pause", False)
        gui.add_button("step (one frame)").on_click(lambda _: on_step())
        self.speed = gui.add_slider("speed", 0.1, 2.0, 0.1, 1.0)
        self.follow = gui.add_checkbox("camera follows the robot", False)
        self.rtf = gui.add_markdown("real-time factor: -")
        self.timing = gui.add_markdown("")
        self.falls = gui.add_markdown("falls since reset: 0")

    def show(self, sim: AlmaSim, sim_s: float, busy_s: float, frame_s: float) -> None:
        """The readouts after a frame that simulated ``sim_s`` in ``busy_s`` of wall time
        (its budget: ``frame_s``)."""
        if self.pause.value and sim_s == 0.0:
            self.rtf.content = f"real-time factor: paused (t = {sim.time:.2f} s)"
        else:
            rtf = sim_s / max(busy_s, frame_s)
            behind = "  **(falling behind)**" if busy_s > frame_s else ""
            self.rtf.content = f"real-time factor: {rtf:.2f} (t = {sim.time:.2f} s){behind}"
        st = sim.stats
        self.timing.content = (
            f"physics {st.physics_ms:.2f} ms/step, policy {st.policy_ms:.2f} ms, "
            f"MPC {st.mpc_ms:.2f} ms ({st.mpc_status}), wrench {st.wrench_ms:.2f} ms"
        )
        self.falls.content = falls_text(sim.falls, sim.time - sim.reset_time)


def falls_text(falls: list[float], since_s: float) -> str:
    """The Sim tab's fall count: how many since the last reset, in how long (``since_s``),
    and at which sim times (the last five)."""
    if not falls:
        return f"falls since reset: **0** in {since_s:.0f} s"
    when = ", ".join(f"{t:.1f} s" for t in falls[-5:])
    more = f" (last 5 of {len(falls)})" if len(falls) > 5 else ""
    return f"falls since reset: **{len(falls)}** in {since_s:.0f} s, at {when}{more}"


def ee_text(sim: AlmaSim) -> str:
    """The Control tab's end-effector readout: its distance from the target, and whether
    the MPC holds the base at its station-keeping anchor."""
    anchor = None if sim.plan is None else sim.plan.anchor
    if not sim.base_can_walk:
        base = "base pinned (no walking policy or a manual command)"
    elif anchor is None:
        base = "base free to walk"
    else:
        p, _ = sim.base_frame()
        base = f"base held, {100 * math.dist(p[0:2], anchor[0:2]):.1f} cm from its anchor"
    return f"end-effector error: **{100 * sim.ee_error_m:.1f} cm**; {base}"
