"""viser front end of the lab: ALMA live in the browser.

The sim loop owns ``AlmaSim``; GUI callbacks only put closures on a queue that the loop
drains between frames, so several browser tabs can drive one robot and their changes are
serialised. Each frame streams body poses, the predicted and measured wrench arrows, the
planned end-effector path and the plots inside ``server.atomic()``. The GUI is one tab per
function (Control, Wrench, Sim, Plots, Record), each built by its own method; scene
drawing is ``lab.app.drawing``, the plots ``lab.app.plots``, recording
``lab.app.recorder``.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import viser

from lab.app.drawing import (
    ARROW_SCALE,
    PLAN_COLOR,
    PLAN_THICKNESS,
    Overlay,
    terrain_mesh,
    wrench_overlay,
    wrench_segments,
)
from lab.app.plots import LivePlots
from lab.app.recorder import Recorder
from lab.app.sim import AlmaSim
from lab.learning.manifest import available_policies
from lab.robot import ARM_CONFIGS, ARMED_CONFIG_NAMES
from lab.robot.meshes import body_meshes
from lab.terrain import available_scenes
from lab.wrench import HORIZONS_S


@dataclass
class ViewerConfig:
    host: str = "0.0.0.0"
    port: int = 8080
    arm: str = "heavy"
    scene: str = "flat"
    fps: float = 30.0
    use_meshes: bool = True
    policy: str | None = None
    record: Path | None = None
    mpc_thread: bool = True  # the MPC solves beside the loop (``lab.app.sim`` docstring)
    mpc_worker: str = "thread"  # or "process": in a child process (``lab.app.sim``)


class LabViewer:
    def __init__(self, cfg: ViewerConfig):
        self.cfg = cfg
        self.sim = AlmaSim(cfg.arm, cfg.scene, cfg.policy, mpc_thread=cfg.mpc_thread,
                           mpc_worker=cfg.mpc_worker)  # fmt: skip
        self.commands: queue.Queue[Callable[[], None]] = queue.Queue()
        self.server = viser.ViserServer(
            host=cfg.host, port=cfg.port, label="ALMA Lab", verbose=False
        )
        self.server.scene.set_up_direction("+z")
        self.server.scene.configure_environment_map(hdri=None)
        self.running = True
        self.speed = 1.0
        self.step_once = False
        self.recorder: Recorder | None = None
        self.scene_jobs: list = []  # scene.viser builds of stopped recordings

        @self.server.on_client_connect
        def _(client: viser.ClientHandle) -> None:
            client.camera.position = (1.6, -2.2, 1.3)
            client.camera.look_at = (0.2, 0.0, 0.45)
            client.camera.up_direction = (0.0, 0.0, 1.0)

        self._build_gui()
        self._build_scene()
        if cfg.record is not None:
            self._start_recording(cfg.record)

    # -- GUI ------------------------------------------------------------------------------
    def _enqueue(self, fn: Callable[[], None]) -> None:
        self.commands.put(fn)

    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.add_markdown("**ALMA Lab**: ANYmal C + DynaArm-like arm in MuJoCo (Ma et al. 2022)")
        self.status = gui.add_markdown("starting ...")
        self.message = gui.add_markdown("")
        tabs = gui.add_tab_group()
        with tabs.add_tab("Control"):
            self._control_tab(gui)
        with tabs.add_tab("Wrench"):
            self._wrench_tab(gui)
        with tabs.add_tab("Sim"):
            self._sim_tab(gui)
        with tabs.add_tab("Plots"):
            self._plots_tab(gui)
        with tabs.add_tab("Record"):
            self._record_tab(gui)

    def _control_tab(self, gui: viser.GuiApi) -> None:
        """Policy, arm configuration, base command and terrain, push."""
        with gui.add_folder("Policy"):
            self.policy_dd = gui.add_dropdown(
                "variant", self.sim.policy_names(), initial_value=self.sim.policy_name
            )
            self.policy_text = gui.add_markdown(self._policy_blurb())

            @self.policy_dd.on_update
            def _(_) -> None:
                name = self.policy_dd.value
                self._enqueue(lambda: self._set_policy(name))

        with gui.add_folder("Arm"):
            self.arm_dd = gui.add_dropdown(
                "configuration", ARMED_CONFIG_NAMES, initial_value=self.cfg.arm
            )
            self.arm_text = gui.add_markdown(self._arm_text(self.cfg.arm))
            self.target_text = gui.add_markdown("drag the gizmo to move the end-effector target")
            self.ee_text = gui.add_markdown(ee_text(self.sim))
            self.payload = gui.add_slider(
                "hidden payload (kg)", 0.0, self.sim.PAYLOAD_MAX_KG, 0.5, self.sim.payload_kg,
                hint="a mass at the end-effector in MuJoCo only: the MPC and the wrench "
                "prediction do not know it, the measured arm wrench does",
            )  # fmt: skip
            self.payload_text = gui.add_markdown(self._payload_text())
            self.payload.on_update(lambda _: self._enqueue(self._apply_payload))

            @self.arm_dd.on_update
            def _(_) -> None:
                name = self.arm_dd.value
                self._enqueue(lambda: self._set_arm(name))

        with gui.add_folder("Base"):
            self.manual = gui.add_checkbox("manual command (overrides the MPC)", False)
            self.v_x = gui.add_slider("v_x (m/s)", -0.5, 0.5, 0.05, 0.0)
            self.v_y = gui.add_slider("v_y (m/s)", -0.5, 0.5, 0.05, 0.0)
            self.w_z = gui.add_slider("w_z (rad/s)", -0.5, 0.5, 0.05, 0.0)
            self.command_text = gui.add_markdown(self._command_text())
            for h in (self.manual, self.v_x, self.v_y, self.w_z):
                h.on_update(lambda _: self._enqueue(self._apply_command))
            self.scene_dd = gui.add_dropdown(
                "terrain", available_scenes(), initial_value=self.cfg.scene
            )

            @self.scene_dd.on_update
            def _(_) -> None:
                name = self.scene_dd.value
                self._enqueue(lambda: self._set_scene(name))

            reset = gui.add_button("Reset")
            reset.on_click(lambda _: self._enqueue(self._reset))

        with gui.add_folder("Push"):
            self.push_force = gui.add_slider("force (N)", 0.0, 300.0, 10.0, 100.0)
            self.push_dir = gui.add_slider("direction (deg, base frame)", -180.0, 180.0, 5.0, 90.0)
            self.push_dur = gui.add_slider("duration (s)", 0.1, 3.0, 0.1, 1.0)
            self.push_ann = gui.add_slider("announced ahead (s)", 0.0, 1.0, 0.1, 1.0)
            self.push_text = gui.add_markdown(self._push_text())
            for h in (self.push_force, self.push_dir, self.push_dur, self.push_ann):
                h.on_update(lambda _: self._enqueue(self._echo_push))
            btn = gui.add_button("Push")
            btn.on_click(lambda _: self._enqueue(self._push))

    def _wrench_tab(self, gui: viser.GuiApi) -> None:
        """Arrow scales, per-horizon occlusion of the wrench observation, contacts."""
        gui.add_markdown(
            "Arrows above the base (half a metre over its origin):\n\n"
            "- 🟥 predicted force at t+0 ... t+0.8 s (dark to light)\n"
            "- 🟦 predicted torque (right-hand axis; behind the forces)\n"
            "- 🟩 measured arm force at the mount (MuJoCo)\n"
            "- 🟪 a student's decoded external force: what it estimates from "
            "proprioception and the scan alone"
        )
        self.show_wrench = gui.add_checkbox("show wrench arrows", True)
        self.f_scale = gui.add_slider("force scale (m/N)", 0.001, 0.02, 0.001, ARROW_SCALE)
        self.t_scale = gui.add_slider("torque scale (m/Nm)", 0.001, 0.02, 0.001, ARROW_SCALE)
        self.occ = [gui.add_checkbox(f"occlude t+{h:.1f} s", False) for h in HORIZONS_S]
        for h in self.occ:
            h.on_update(lambda _: self._enqueue(self._apply_occlusion))
        self.show_contacts = gui.add_checkbox("show contact forces", False)

    def _sim_tab(self, gui: viser.GuiApi) -> None:
        """Pause, step, speed, camera, real-time factor, timings and falls."""
        self.pause = gui.add_checkbox("pause", False)
        step = gui.add_button("step (one frame)")
        step.on_click(lambda _: setattr(self, "step_once", True))
        self.speed_sl = gui.add_slider("speed", 0.1, 2.0, 0.1, 1.0)
        self.speed_sl.on_update(lambda _: setattr(self, "speed", float(self.speed_sl.value)))
        self.follow = gui.add_checkbox("camera follows the robot", False)
        self.rtf = gui.add_markdown("real-time factor: -")
        self.timing = gui.add_markdown("")
        self.falls_md = gui.add_markdown("falls since reset: 0")

    def _plots_tab(self, gui: viser.GuiApi) -> None:
        self.plots = LivePlots(gui)
        export = gui.add_button("export plots (PNG)")
        export.on_click(lambda _: self._enqueue(self._export_plots))

    def _record_tab(self, gui: viser.GuiApi) -> None:
        self.rec_path = gui.add_text("path", "recordings/session")
        self.rec_btn = gui.add_button("Start recording")
        self.rec_text = gui.add_markdown("not recording")

        @self.rec_btn.on_click
        def _(_) -> None:
            self._enqueue(self._toggle_recording)

    # A number box given text it cannot parse ("abc", "NaN", "") is left blank by the
    # browser and sends nothing, so the server never learns of it; "1e9" arrives as "19"
    # (the box drops the "e") and "-5" or "400" arrive, then clamped to the slider's range.
    # Each folder therefore says, under its sliders, the values in force: what the sim
    # uses, whatever a box shows.
    @staticmethod
    def _in_range(h) -> float:
        """``h.value`` clamped to the slider's [min, max] (the server can see a typed value
        before the browser clamps it)."""
        v = float(h.value)
        return float(np.clip(v, h.min, h.max)) if np.isfinite(v) else float(h.min)

    def _push_text(self) -> str:
        f, d = self._in_range(self.push_force), self._in_range(self.push_dir)
        dur, ann = self._in_range(self.push_dur), self._in_range(self.push_ann)
        return (
            f"in force: **{f:.0f} N** toward **{d:.0f}°** for **{dur:.1f} s**, "
            f"announced **{ann:.1f} s** ahead"
        )

    def _echo_push(self) -> None:
        self.push_text.content = self._push_text()

    def _command_text(self) -> str:
        if not self.manual.value:
            return "in force: the MPC's base command"
        v = [self._in_range(h) for h in (self.v_x, self.v_y, self.w_z)]
        return f"in force: v_x **{v[0]:.2f}** m/s, v_y **{v[1]:.2f}** m/s, w_z **{v[2]:.2f}** rad/s"

    def _payload_text(self) -> str:
        return f"in force: **{self.sim.payload_kg:.1f} kg**"

    @staticmethod
    def _arm_text(name: str) -> str:
        cfg = ARM_CONFIGS.get(name)
        return cfg.description if cfg is not None else ""

    # -- commands (run in the sim thread) ---------------------------------------------------
    def _set_policy(self, name: str) -> None:
        try:
            self.sim.set_policy(name)
        except ValueError as e:
            self.policy_dd.value = self.sim.policy_name  # the previous one keeps running
            raise ValueError(f"policy not switched, {self.sim.policy_name!r} kept: {e}") from e
        self.policy_text.content = self._policy_blurb()

    def _policy_blurb(self) -> str:
        """The Policy panel's line under the dropdown: the running policy's description
        and checkpoint."""
        if self.sim.policy is None:
            return "No policy: the legs hold the stance under the joint PD."
        entry = available_policies().get(self.sim.policy_name)
        what = entry.description if entry is not None else ""
        return f"{what} ({self.sim.policy.path.parent.name}/{self.sim.policy.path.name})"

    def _set_arm(self, name: str) -> None:
        self.sim.set_arm(name)
        self.arm_text.content = self._arm_text(name)
        self._build_robot()
        self.gizmo.position = tuple(self.sim.target_w)

    def _set_scene(self, name: str) -> None:
        self.sim.set_scene(name)
        self._build_scene()

    def _reset(self) -> None:
        self.sim.reset()
        self._build_robot()
        self.gizmo.position = tuple(self.sim.target_w)
        self.pause.value = False

    def _apply_command(self) -> None:
        if self.manual.value:
            v = [self._in_range(h) for h in (self.v_x, self.v_y, self.w_z)]
            self.sim.set_manual_command(np.array(v))
        else:
            self.sim.set_manual_command(None)
        self.command_text.content = self._command_text()

    def _apply_payload(self) -> None:
        try:
            self.sim.set_payload(self.payload.value)
        except ValueError:
            self.payload.value = self.sim.payload_kg  # the value in force
            raise
        finally:
            self.payload_text.content = self._payload_text()

    def _apply_occlusion(self) -> None:
        self.sim.set_occlusion(np.array([h.value for h in self.occ]))

    def _push(self) -> None:
        _, R = self.sim.base_frame()
        a = np.radians(self._in_range(self.push_dir))
        f_b = np.array([np.cos(a), np.sin(a), 0.0]) * self._in_range(self.push_force)
        ann = self._in_range(self.push_ann)
        self.sim.start_push(R @ f_b, self._in_range(self.push_dur), announce_s=ann, delay_s=ann)

    def _set_target(self, p: np.ndarray) -> None:
        d = self.sim.set_target(p)
        if d > 0.01:
            self.target_text.content = (
                f"target out of reach by {d:.2f} m: tracking the closest point"
            )
        else:
            self.target_text.content = "target reachable"

    # -- scene ----------------------------------------------------------------------------
    def _build_scene(self) -> None:
        sc = self.server.scene
        if self.sim.terrain is None:
            sc.add_grid("/ground", width=20.0, height=20.0, plane_opacity=0.6,
                        plane_color=(200, 210, 200))  # fmt: skip
        else:
            sc.add_mesh_trimesh("/ground", terrain_mesh(self.sim.terrain))
        self._build_robot()
        self.gizmo = sc.add_transform_controls(
            "/target", scale=0.25, disable_rotations=True, position=tuple(self.sim.target_w)
        )

        @self.gizmo.on_update
        def _(_) -> None:
            p = np.array(self.gizmo.position, dtype=float)
            self._enqueue(lambda: self._set_target(p))

        self.reach = sc.add_icosphere("/target_reachable", radius=0.03, color=(30, 180, 80))
        self._draw_overlays()

    def _build_robot(self) -> None:
        sc = self.server.scene
        if hasattr(self, "handles"):
            for h in self.handles.values():
                h.remove()
        meshes = body_meshes(self.sim.desc, use_meshes=self.cfg.use_meshes)
        self.handles = {}
        for name, mesh in meshes.items():
            self.handles[self.sim.model.body(name).id] = sc.add_mesh_trimesh(
                f"/robot/{name}", mesh, cast_shadow=False, receive_shadow=False
            )
        self._stream()

    def _overlays(self) -> dict[str, Overlay]:
        """The per-frame nodes: the wrench arrows, the plan's end-effector path and the
        feet's contact forces, created on first use and then updated in place."""
        if not hasattr(self, "_overlay"):
            sc = self.server.scene
            self._overlay = {
                "wrench": wrench_overlay(sc),
                "plan": Overlay(lambda p, c, v: sc.add_line_segments(
                    "/plan", p, c, thickness=PLAN_THICKNESS, visible=v)),
                "contacts": Overlay(lambda p, c, v: sc.add_arrows(
                    "/contacts", p, c, visible=v, shaft_radius=0.006, head_radius=0.015,
                    head_length=0.03)),
            }  # fmt: skip
        return self._overlay

    def _draw_overlays(self) -> None:
        sim, ov = self.sim, self._overlays()
        origin, R = sim.base_frame()
        pts, cols = wrench_segments(origin, R, sim.wrench_pred_b, sim.wrench_meas_b,
                                    self.f_scale.value, self.t_scale.value,
                                    sim.wrench_decoded_b)  # fmt: skip
        ov["wrench"].draw(pts, cols, self.show_wrench.value)
        if sim.plan is not None:
            ee = sim.plan.ee_w
            if np.all(np.isfinite(ee)):
                seg = np.stack([ee[:-1], ee[1:]], axis=1)
                ov["plan"].draw(seg, np.broadcast_to(np.array(PLAN_COLOR), seg.shape))
        self.reach.position = tuple(sim.target_w)
        if self.show_contacts.value:
            s = sim.loco.state(sim.data)
            f = s.foot_force_w[0] * self.f_scale.value
            p0 = s.foot_pos_w[0]
            ov["contacts"].draw(np.stack([p0, p0 + f + 1e-4], 1), np.full((4, 3), 90))
        else:
            ov["contacts"].remove()

    def _stream(self) -> None:
        pos, quat = self.sim.body_poses()
        with self.server.atomic():
            for bid, h in self.handles.items():
                h.position = pos[bid]
                h.wxyz = quat[bid]
            if hasattr(self, "gizmo"):
                self._draw_overlays()

    def _export_plots(self) -> None:
        out = self.plots.export(Path(self.rec_path.value).with_suffix("") / "plots.png")
        self.message.content = f"plots written to `{out}`"

    # -- recording ----------------------------------------------------------------------------
    def _toggle_recording(self) -> None:
        if self.recorder is None:
            self._start_recording(Path(self.rec_path.value))
        else:
            self._stop_recording()

    def _start_recording(self, path: Path) -> None:
        self.recorder = Recorder(path, self.sim, self.f_scale.value, self.t_scale.value)
        self.rec_btn.label = "Stop recording"
        self.rec_text.content = f"recording to `{path}`"

    def _stop_recording(self, wait: bool = False) -> None:
        """Finish the signal log; its scene is drawn in another process (``wait``: until
        it is written, as on shutdown)."""
        if self.recorder is not None:
            path = self.recorder.path
            self.scene_jobs.append((path, self.recorder.close(wait=wait)))
            self.recorder = None
            self.rec_btn.label = "Start recording"
            self.rec_text.content = f"saved `{path}`; drawing its scene ..."
        self._poll_scene_jobs()

    def _poll_scene_jobs(self) -> None:
        for path, job in list(self.scene_jobs):
            if job.poll() is None:
                continue
            self.scene_jobs.remove((path, job))
            if job.returncode == 0:
                self.rec_text.content = f"saved `{path}` (replay: `python app.py --replay {path}`)"
            else:
                log = Path(path) / "scene.log"
                err = (log.read_text() if log.is_file() else "").strip().splitlines()
                self.rec_text.content = (
                    f"saved `{path}/signals.mcap`; drawing scene.viser failed "
                    f"({err[-1] if err else job.returncode}); `--replay` draws it again"
                )

    # -- loop -----------------------------------------------------------------------------
    def _drain(self) -> None:
        while True:
            try:
                cmd = self.commands.get_nowait()
            except queue.Empty:
                return
            try:
                cmd()
                self.message.content = ""
            except (ValueError, OSError) as e:  # bad input: say so, keep running
                self.message.content = f"**rejected:** {e}"

    def loop(self) -> None:
        dt_frame = 1.0 / self.cfg.fps
        frame = 0
        debt = 0.0  # physics steps owed to real time (carries the fraction between frames)
        while self.running:
            t0 = time.perf_counter()
            self._drain()
            debt += self.speed * dt_frame / self.sim.model.opt.timestep
            steps = int(debt)
            debt -= steps
            if (not self.pause.value and steps > 0) or self.step_once:
                self.step_once = False
                self.sim.step(max(steps, 1))
                if self.sim.diverged:
                    self.status.content = "**simulation diverged**: press Reset"
                    self.pause.value = True
                if self.recorder is not None:
                    self.recorder.log()
            self._stream()
            if frame % 3 == 0:
                self.plots.update(self.sim)
            if frame % 30 == 0 and self.scene_jobs:
                self._poll_scene_jobs()
            frame += 1
            if self.follow.value:
                origin, _ = self.sim.base_frame()
                for c in self.server.get_clients().values():
                    c.camera.look_at = tuple(origin)
            busy = time.perf_counter() - t0
            rtf = steps * self.sim.model.opt.timestep / max(busy, dt_frame)
            self.rtf.content = f"real-time factor: {rtf:.2f} (t = {self.sim.time:.1f} s)" + (
                "  **(falling behind)**" if busy > dt_frame else ""
            )
            st = self.sim.stats
            self.timing.content = (
                f"physics {st.physics_ms:.2f} ms/step, policy {st.policy_ms:.2f} ms, "
                f"MPC {st.mpc_ms:.2f} ms ({st.mpc_status}), wrench {st.wrench_ms:.2f} ms"
            )
            self.falls_md.content = falls_text(self.sim.falls, self.sim.time - self.sim.reset_time)
            if frame % 3 == 0:
                self.ee_text.content = ee_text(self.sim)
            if not self.sim.diverged:
                fallen = " (fallen: press Reset)" if self.sim.fallen else ""
                self.status.content = (
                    f"arm **{self.sim.arm}** on **{self.sim.scene}**, "
                    f"policy *{self.sim.policy_name}*{fallen}"
                )
            time.sleep(max(0.0, dt_frame - busy))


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


def run(cfg: ViewerConfig) -> None:
    import torch

    # Each control step evaluates the policy on a batch of one: torch's intra-op threads
    # only add synchronisation there, and they compete with the server's threads.
    torch.set_num_threads(1)
    viewer = LabViewer(cfg)
    print(f"ALMA Lab running: open http://localhost:{cfg.port} (Ctrl-C to quit)", flush=True)
    thread = threading.Thread(target=viewer.loop, daemon=True)
    thread.start()
    try:
        while thread.is_alive():
            thread.join(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.running = False
        thread.join(10.0)  # the loop finishes its frame
        viewer._stop_recording(wait=True)  # the sim thread is done: finish the files
        for _, job in viewer.scene_jobs:
            job.wait()
        viewer.sim.close()
        viewer.server.stop()
