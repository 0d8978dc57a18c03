"""viser front end of the lab: ALMA live in the browser.

The sim loop owns ``AlmaSim``; GUI callbacks only put closures on a queue that the loop
drains between frames, so several browser tabs can drive one robot and their changes are
serialised. Each frame streams body poses, the predicted and measured wrench arrows, the
planned end-effector path and the plots inside ``server.atomic()``. The GUI is one tab per
function (Control, Wrench, Sim, Plots, Record), each built by its own method; scene
drawing is ``lab.app.drawing``, the plots ``lab.app.plots``, recording
``lab.recording.recorder``.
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

from lab.app.compare import OFFSET_W, CompareRow, compare_table, label_position, twin_target
from lab.app.drawing import (
    ARROW_SCALE,
    DECODED_COLOR,
    HORIZON_COLORS,
    MEASURED_COLOR,
    PLAN_COLOR,
    PLAN_THICKNESS,
    TORQUE_COLORS,
    Overlay,
    legend_html,
    terrain_mesh,
    wrench_overlay,
    wrench_segments,
)
from lab.app.number_boxes import NUMBER_BOX_FIX
from lab.app.plots import LivePlots
from lab.deploy.sim import AlmaSim
from lab.learning.manifest import available_policies
from lab.recording.recorder import Recorder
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
    mpc_thread: bool = True  # the MPC solves beside the loop (``lab.deploy.sim`` docstring)
    mpc_worker: str = "thread"  # or "process": in a child process (``lab.deploy.sim``)
    compare: str | None = None  # a second robot with this policy beside the first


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
        self.twin: AlmaSim | None = None  # compare mode's second robot (``lab.app.compare``)
        self.twin_handles: dict = {}
        if cfg.compare == "stand":
            cfg.compare = AlmaSim.STAND
        if cfg.compare is not None and cfg.compare not in self.sim.policy_names():
            self.sim.close()
            self.server.stop()
            raise ValueError(
                f"--compare {cfg.compare!r}: unknown policy; valid: "
                f"{['stand', *self.sim.policy_names()[1:]]}"
            )

        @self.server.on_client_connect
        def _(client: viser.ClientHandle) -> None:
            client.camera.position = (1.6, -2.2, 1.3)
            client.camera.look_at = (0.2, 0.0, 0.45)
            client.camera.up_direction = (0.0, 0.0, 1.0)

        self._build_gui()
        self._build_scene()
        if cfg.compare is not None:
            self._start_twin(cfg.compare)
        if cfg.record is not None:
            self._start_recording(cfg.record)

    # -- GUI ------------------------------------------------------------------------------
    def _enqueue(self, fn: Callable[[], None]) -> None:
        self.commands.put(fn)

    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.add_html(NUMBER_BOX_FIX)  # a bad entry in a number box shows the value in force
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
        with tabs.add_tab("Plots") as plots_tab:
            self._plots_tab(gui, plots_tab)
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

        with gui.add_folder("Compare"):
            names = self.sim.policy_names()
            first = self.cfg.compare or ("no_wrench" if "no_wrench" in names else names[0])
            self.compare_cb = gui.add_checkbox(
                "second robot", self.cfg.compare is not None,
                hint="a second robot 3 m to the left with the variant below; switching it on "
                "resets both, then every drag, push, payload and occlusion acts on both",
            )  # fmt: skip
            self.compare_dd = gui.add_dropdown("its variant", names, initial_value=first)
            self.compare_md = gui.add_markdown("compare mode off")
            for h in (self.compare_cb, self.compare_dd):
                h.on_update(lambda _: self._enqueue(self._apply_compare))

    def _wrench_tab(self, gui: viser.GuiApi) -> None:
        """Arrow scales, per-horizon occlusion of the wrench observation, contacts."""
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

    def _plots_tab(self, gui: viser.GuiApi, tab) -> None:
        self.plots = LivePlots(gui, tab)
        export = gui.add_button("export plots (PNG)")
        export.on_click(lambda _: self._enqueue(self._export_plots))

    def _record_tab(self, gui: viser.GuiApi) -> None:
        self.rec_path = gui.add_text("path", "recordings/session")
        self.rec_btn = gui.add_button("Start recording")
        self.rec_text = gui.add_markdown("not recording")

        @self.rec_btn.on_click
        def _(_) -> None:
            self._enqueue(self._toggle_recording)

    # A number box given text it cannot parse ("abc", "NaN", "") sends nothing, and the
    # page puts the value in force back into it (``lab.app.number_boxes``); "1e9" arrives
    # as "19" (the box drops the "e") and "-5" or "400" arrive, then clamped to the
    # slider's range. Each folder also says, under its sliders, the values in force.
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
        if self.twin is not None:
            self.twin.set_arm(name)
            self._build_twin()

    def _set_scene(self, name: str) -> None:
        self.sim.set_scene(name)
        self._build_scene()
        if self.twin is not None:
            self.twin.set_scene(name)
            self._build_twin()

    def _reset(self) -> None:
        for sim in self.sims():
            sim.reset()
        self._build_robot()
        if self.twin is not None:
            self._build_twin()
        self.gizmo.position = tuple(self.sim.target_w)
        self.pause.value = False

    def _apply_command(self) -> None:
        c = None
        if self.manual.value:
            c = np.array([self._in_range(h) for h in (self.v_x, self.v_y, self.w_z)])
        for sim in self.sims():
            sim.set_manual_command(c)
        self.command_text.content = self._command_text()

    def _apply_payload(self) -> None:
        try:
            self.sim.set_payload(self.payload.value)
        except ValueError:
            self.payload.value = self.sim.payload_kg  # the value in force
            raise
        finally:
            self.payload_text.content = self._payload_text()
        if self.twin is not None:
            self.twin.set_payload(self.sim.payload_kg)

    def _apply_occlusion(self) -> None:
        for sim in self.sims():
            sim.set_occlusion(np.array([h.value for h in self.occ]))

    def _push(self) -> None:
        a = np.radians(self._in_range(self.push_dir))
        f_b = np.array([np.cos(a), np.sin(a), 0.0]) * self._in_range(self.push_force)
        ann = self._in_range(self.push_ann)
        for sim in self.sims():  # the same push in each robot's base frame
            _, R = sim.base_frame()
            sim.start_push(R @ f_b, self._in_range(self.push_dur), announce_s=ann, delay_s=ann)

    def _set_target(self, p: np.ndarray) -> None:
        if self.twin is not None:  # the same offset from its base (``lab.app.compare``)
            self.twin.set_target(twin_target(self.sim, self.twin, p))
        d = self.sim.set_target(p)
        if d > 0.01:
            self.target_text.content = (
                f"target out of reach by {d:.2f} m: tracking the closest point"
            )
        else:
            self.target_text.content = "target reachable"

    # -- compare mode (``lab.app.compare``) ---------------------------------------------
    def sims(self) -> list[AlmaSim]:
        """The robots the GUI acts on: the first, and the twin in compare mode."""
        return [self.sim] if self.twin is None else [self.sim, self.twin]

    def _apply_compare(self) -> None:
        want = str(self.compare_dd.value) if self.compare_cb.value else None
        if want is None:
            self._stop_twin()
        elif self.twin is None or self.twin.policy_name != want:
            self._start_twin(want)

    def _start_twin(self, policy: str) -> None:
        """Compare mode on with ``policy`` on the twin: both robots restart at the spawn
        point with the same payload, occlusion and base command."""
        names = self.sim.policy_names()
        if policy not in names:
            raise ValueError(f"compare: unknown policy {policy!r}; valid: {names}")
        self._stop_twin()
        twin = AlmaSim(self.sim.arm, self.sim.scene, None, mpc_thread=self.cfg.mpc_thread,
                       mpc_worker=self.cfg.mpc_worker)  # fmt: skip
        twin.set_policy(policy)
        self.sim.reset()
        twin.set_payload(self.sim.payload_kg)
        twin.set_occlusion(self.sim.occlusion)
        twin.set_manual_command(self.sim.manual_command)
        self.twin = twin
        if self.recorder is not None:
            self.recorder.set_twin(twin, OFFSET_W)
        self.compare_cb.value, self.compare_dd.value = True, policy
        self._build_robot()
        self._build_twin()
        self.gizmo.position = tuple(self.sim.target_w)

    def _stop_twin(self) -> None:
        if self.twin is None:
            return
        for h in self.twin_handles.values():
            h.remove()
        self.twin_handles = {}
        self._twin_overlay.remove()
        if self.recorder is not None:
            self.recorder.set_twin(None)
        self.twin.close()
        self.twin = None
        self.compare_cb.value = False
        self.compare_md.content = "compare mode off"

    def _build_twin(self) -> None:
        """The twin's meshes (``/twin/...``), its terrain copy, the two robots' labels and
        the twin's wrench arrows, drawn ``OFFSET_W`` from where it simulates."""
        assert self.twin is not None
        sc, twin = self.server.scene, self.twin
        for h in self.twin_handles.values():
            h.remove()
        self.twin_handles = {}
        for name, mesh in body_meshes(twin.desc, use_meshes=self.cfg.use_meshes).items():
            self.twin_handles[twin.model.body(name).id] = sc.add_mesh_trimesh(
                f"/twin/{name}", mesh, cast_shadow=False, receive_shadow=False
            )
        if twin.terrain is not None:
            self.twin_handles["ground"] = sc.add_mesh_trimesh(
                "/twin_ground", terrain_mesh(twin.terrain), position=tuple(OFFSET_W)
            )
        for key, sim, off in (("label_a", self.sim, np.zeros(3)), ("label_b", twin, OFFSET_W)):
            tag = "A" if key == "label_a" else "B"
            self.twin_handles[key] = sc.add_label(
                f"/{key}", f"{tag}: {sim.policy_name}", position=tuple(label_position(sim, off))
            )
        if not hasattr(self, "_twin_overlay"):
            self._twin_overlay = wrench_overlay(sc, "/twin_wrench")
        self._stream()

    def _stream_twin(self) -> None:
        twin, hs = self.twin, self.twin_handles
        assert twin is not None
        pos, quat = twin.body_poses()
        for bid, h in hs.items():
            if isinstance(bid, int):
                h.position = pos[bid] + OFFSET_W
                h.wxyz = quat[bid]
        hs["label_a"].position = tuple(label_position(self.sim, np.zeros(3)))
        hs["label_b"].position = tuple(label_position(twin, OFFSET_W))
        origin, R = twin.base_frame()
        pts, cols = wrench_segments(origin + OFFSET_W, R, twin.wrench_pred_b,
                                    twin.wrench_meas_b, self.f_scale.value, self.t_scale.value,
                                    twin.wrench_decoded_b)  # fmt: skip
        self._twin_overlay.draw(pts, cols, self.show_wrench.value)

    def compare_rows(self) -> list[CompareRow]:
        """The compare panel's rows: robot A (the first) and B (the twin)."""
        rows = [CompareRow.of("A", self.sim)]
        if self.twin is not None:
            rows.append(CompareRow.of("B", self.twin))
        return rows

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
            if self.twin is not None and self.twin_handles:
                self._stream_twin()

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
        if self.twin is not None:
            self.recorder.set_twin(self.twin, OFFSET_W)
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
                for sim in self.sims():  # lockstep
                    sim.step(max(steps, 1))
                if any(sim.diverged for sim in self.sims()):
                    self.status.content = "**simulation diverged**: press Reset"
                    self.pause.value = True
                if self.recorder is not None:
                    self.recorder.log()
            self._stream()
            if frame % 3 == 0:
                self.plots.update(self.sim, self.twin)
                if self.twin is not None:
                    self.compare_md.content = compare_table(self.compare_rows())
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
        if viewer.twin is not None:
            viewer.twin.close()
        viewer.server.stop()
