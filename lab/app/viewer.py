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

import functools
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import viser

from lab.app import compare as twins
from lab.app.compare import OFFSET_W, CompareRow, TwinView, compare_table, twin_target
from lab.app.drawing import RobotOverlays, add_ground, object_meshes
from lab.app.number_boxes import NUMBER_BOX_FIX
from lab.app.panels import (
    BasePanel,
    ComparePanel,
    PushPanel,
    SimPanel,
    WrenchPanel,
    ee_text,
    in_range,
)
from lab.app.plots import LivePlots
from lab.app.policy_panel import PolicyPanel
from lab.app.record_panel import RecordPanel
from lab.app.task_panel import TaskPanel, progress_text
from lab.deploy.sim import AlmaSim
from lab.recording.recorder import Recorder
from lab.robot import ARM_CONFIGS, ARMED_CONFIG_NAMES
from lab.robot.meshes import body_meshes
from lab.tasks.demo import DemoRunner
from lab.terrain import available_scenes


@dataclass
class ViewerConfig:
    """Run the interactive lab."""

    host: str = "0.0.0.0"
    port: int = 8080
    arm: str = "heavy"  # light | heavy | long | wrist | brick
    scene: str = "flat"  # a scene file in scenes/ (flat, rough, steps, stairs, curriculum)
    fps: float = 30.0  # frames streamed to the browser per second
    primitives: bool = False  # draw primitive shapes instead of ANYmal's meshes
    # a policy name from the Policy panel; "" the manifest's first (the paper's student,
    # "ours"), "stand" the joint PD without a policy
    policy: str = ""
    record: Path | None = None  # record the session into this directory from the start
    # solve the arm MPC in its own thread beside the loop (plans then start one MPC period,
    # 10 ms, after the state they were planned from); --no-mpc-thread: the experiments' loop
    mpc_thread: bool = True
    # where that solve runs: a "thread", or a "process" with its own interpreter (the
    # tick's Python then does not contend with the loop's for the GIL; the same plans to
    # the bit)
    mpc_worker: Literal["thread", "process"] = "thread"
    # compare mode: a second robot with this policy (e.g. no_wrench) beside the first,
    # under the same drags, pushes, payload and occlusion; "" off
    compare: str = ""

    def policy_name(self) -> str | None:
        """``policy`` as ``AlmaSim`` takes it: a Policy panel name, or None for the PD."""
        from lab.learning.manifest import default_policy

        return {"": default_policy(), "stand": None}.get(self.policy, self.policy)


class LabViewer:
    def __init__(self, cfg: ViewerConfig):
        self.cfg = cfg
        self.sim = AlmaSim(cfg.arm, cfg.scene, cfg.policy_name(), mpc_thread=cfg.mpc_thread,
                           mpc_worker=cfg.mpc_worker)  # fmt: skip
        self.commands: queue.Queue[Callable[[], None]] = queue.Queue()
        self.server = viser.ViserServer(
            host=cfg.host, port=cfg.port, label="ALMA Lab", verbose=False
        )
        self.server.scene.set_up_direction("+z")
        self.server.scene.configure_environment_map(hdri=None)
        self.running = True
        self.step_once = False
        self.frames = 0  # frames the loop has run (streamed to the page)
        self.twin: AlmaSim | None = None  # compare mode's second robot (``lab.app.compare``)
        self.twin_view = TwinView(self.server.scene, not cfg.primitives)
        # compare mode's second policy, as the Policy panel names it (None: off)
        self.compare_with = {"": None, "stand": AlmaSim.STAND}.get(cfg.compare, cfg.compare)
        if self.compare_with is not None and self.compare_with not in self.sim.policy_names():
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
        if self.compare_with is not None:
            self._start_twin(self.compare_with)
        if cfg.record is not None:
            self._start_recording(cfg.record)

    # -- GUI ------------------------------------------------------------------------------
    def _enqueue(self, fn: Callable[[], None]) -> None:
        self.commands.put(fn)

    def _bind(self, handle, fn: Callable[[str], None]) -> None:
        """On an edit of ``handle``, queue ``fn`` with the value it has then."""
        handle.on_update(lambda _: self._enqueue(functools.partial(fn, str(handle.value))))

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
            self.wrench = WrenchPanel(gui, lambda: self._enqueue(self._apply_occlusion))
        with tabs.add_tab("Sim"):
            self.simp = SimPanel(gui, lambda: setattr(self, "step_once", True))
        with tabs.add_tab("Plots") as plots_tab:
            self._plots_tab(gui, plots_tab)
        with tabs.add_tab("Record"):
            self.record = RecordPanel(gui, lambda: self._enqueue(self._toggle_recording))

    def _control_tab(self, gui: viser.GuiApi) -> None:
        """Policy, arm configuration, base command and terrain, push."""
        q = self._enqueue
        with gui.add_folder("Policy"):
            self.policy_panel = PolicyPanel(gui, lambda: self.sim, self._bind)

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
            self.payload.on_update(lambda _: q(self._apply_payload))
            fb = gui.add_checkbox("arm makes up for the base's motion", self.sim.base_feedback,
                                  hint="joints corrected for the measured base motion")  # fmt: skip
            fb.on_update(lambda _: q(lambda: twins.set_all(self.sims(), "base_feedback", fb.value)))
            self._bind(self.arm_dd, self._set_arm)

        with gui.add_folder("Base"):
            self.base = BasePanel(gui, available_scenes(), self.cfg.scene,
                                  on_command=lambda: q(self._apply_command),
                                  on_scene=lambda name: q(lambda: self._set_scene(name)),
                                  on_reset=lambda: q(self._reset))  # fmt: skip
        with gui.add_folder("Task"):
            self.task_panel = TaskPanel(gui, on_task=lambda: q(self._set_task),
                                        on_grasp=lambda: q(twins.each(self.sims, "grasp")),
                                        on_release=lambda: q(twins.each(self.sims, "release")),
                                        on_demo=lambda: q(self._start_demo),
                                        on_option=lambda k, on: q(lambda: twins.set_all(
                                            self.sims(), k, on)))  # fmt: skip
        with gui.add_folder("Push"):
            self.push = PushPanel(gui, on_edit=lambda: self._enqueue(self._echo_push),
                                  on_push=lambda: self._enqueue(self._push))  # fmt: skip
        with gui.add_folder("Compare"):
            self.compare = ComparePanel(gui, self.sim.policy_names(), self.compare_with,
                                        lambda: self._enqueue(self._apply_compare))  # fmt: skip

    def _plots_tab(self, gui: viser.GuiApi, tab) -> None:
        self.plots = LivePlots(gui, tab)
        export = gui.add_button("export plots (PNG)")
        export.on_click(lambda _: self._enqueue(self._export_plots))

    def _echo_push(self) -> None:
        self.push.text.content = self.push.describe()

    def _payload_text(self) -> str:
        return f"in force: **{self.sim.payload_kg:.1f} kg**"

    @staticmethod
    def _arm_text(name: str) -> str:
        cfg = ARM_CONFIGS.get(name)
        return cfg.description if cfg is not None else ""

    # -- commands (run in the sim thread) ---------------------------------------------------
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

    def _set_task(self) -> None:
        """The Task folder's task and masses, its objects built anew (the robot respawns)."""
        self.task_panel.demos = []
        self.sim.set_task(self.task_panel.spec())
        self._build_robot()
        self.gizmo.position = tuple(self.sim.target_w)
        if self.twin is not None:
            self.twin.set_task(self.sim.task_spec)
            self._build_twin()

    def _start_demo(self) -> None:
        if self.task_panel.spec() != self.sim.task_spec or self.sim.task.grasp.held:
            self._set_task()  # the demo starts from the task as set, the hand open
        self.task_panel.demos = [DemoRunner(sim) for sim in self.sims()]

    def _reset(self) -> None:
        for sim in self.sims():
            sim.reset()
        self._build_robot()
        if self.twin is not None:
            self._build_twin()
        self.gizmo.position = tuple(self.sim.target_w)
        self.simp.pause.value = False

    def _apply_command(self) -> None:
        c = self.base.command()
        for sim in self.sims():
            sim.set_manual_command(c)
        self.base.text.content = self.base.describe()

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
            sim.set_occlusion(self.wrench.occlusion())

    def _push(self) -> None:
        f_b, p = self.push.force_b(), self.push
        ann, dur = in_range(p.announce), in_range(p.duration)
        for sim in self.sims():  # the same push in each robot's base frame
            _, R = sim.base_frame()
            sim.start_push(R @ f_b, dur, announce_s=ann, delay_s=ann)

    def _set_target(self, p: np.ndarray) -> None:
        if self.twin is not None:  # the same offset from its base (``lab.app.compare``)
            self.twin.set_target(twin_target(self.sim, self.twin, p))
        d = self.sim.set_target(p)
        far = f"target out of reach by {d:.2f} m: tracking the closest point"
        self.target_text.content = far if d > 0.01 else "target reachable"

    # -- compare mode (``lab.app.compare``) ---------------------------------------------
    def sims(self) -> list[AlmaSim]:
        """The robots the GUI acts on: the first, and the twin in compare mode."""
        return [self.sim] if self.twin is None else [self.sim, self.twin]

    def _apply_compare(self) -> None:
        want = self.compare.wanted()
        if want is None:
            self._stop_twin()
        elif self.twin is None or self.twin.policy_name != want:
            self._start_twin(want)

    def _start_twin(self, policy: str) -> None:
        """Compare mode on with ``policy`` on the twin: both robots restart at the spawn
        point with the same task, payload, occlusion and base command (``follow``)."""
        names = self.sim.policy_names()
        if policy not in names:
            raise ValueError(f"compare: unknown policy {policy!r}; valid: {names}")
        self._stop_twin()
        twin = AlmaSim(self.sim.arm, self.sim.scene, None, mpc_thread=self.cfg.mpc_thread,
                       mpc_worker=self.cfg.mpc_worker)  # fmt: skip
        twin.set_policy(policy)
        self.sim.reset()
        self.task_panel.demos, self.twin = [], twin
        twins.follow(self.sim, twin)
        if self.recorder is not None:
            self.recorder.set_twin(twin, OFFSET_W)
        self.compare.on.value, self.compare.policy.value = True, policy
        self._build_robot()
        self._build_twin()
        self.gizmo.position = tuple(self.sim.target_w)

    def _stop_twin(self) -> None:
        if self.twin is None:
            return
        self.twin_view.remove()
        if self.recorder is not None:
            self.recorder.set_twin(None)
        self.twin.close()
        self.twin = None
        self.compare.on.value = False
        self.compare.table.content = "compare mode off"

    def _build_twin(self) -> None:
        assert self.twin is not None
        self.twin_view.build(self.sim, self.twin)
        self._stream()

    def compare_rows(self) -> list[CompareRow]:
        """The compare panel's rows: robot A (the first) and B (the twin)."""
        rows = [CompareRow.of("A", self.sim)]
        if self.twin is not None:
            rows.append(CompareRow.of("B", self.twin))
        return rows

    # -- scene ----------------------------------------------------------------------------
    def _build_scene(self) -> None:
        sc = self.server.scene
        self.ground_triangles = add_ground(sc, "/ground", self.sim.terrain)[1]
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
        meshes = body_meshes(self.sim.desc, use_meshes=not self.cfg.primitives)
        self.robot_triangles = sum(len(m.faces) for m in meshes.values())
        self.handles = {}
        for name, mesh in meshes.items():
            self.handles[self.sim.model.body(name).id] = sc.add_mesh_trimesh(
                f"/robot/{name}", mesh, cast_shadow=False, receive_shadow=False
            )
        for bid, (name, mesh) in object_meshes(self.sim.model, self.sim.base_body).items():
            self.handles[bid] = sc.add_mesh_trimesh(f"/objects/{name}", mesh, cast_shadow=False)
        self._stream()

    def _draw_overlays(self) -> None:
        if not hasattr(self, "overlays"):
            self.overlays = RobotOverlays(self.server.scene)
        w = self.wrench
        self.overlays.draw(self.sim, self._scales(), w.show_wrench.value, w.show_contacts.value)
        self.reach.position = tuple(self.sim.target_w)

    def _scales(self) -> tuple[float, float]:
        return self.wrench.scales()

    def _stream(self) -> None:
        pos, quat = self.sim.body_poses()
        with self.server.atomic():
            for bid, h in self.handles.items():
                h.position = pos[bid]
                h.wxyz = quat[bid]
            if hasattr(self, "gizmo"):
                self._draw_overlays()
            if self.twin is not None:
                self.twin_view.stream(
                    self.sim, self.twin, self._scales(), self.wrench.show_wrench.value
                )

    def _export_plots(self) -> None:
        out = self.plots.export(Path(self.record.path.value).with_suffix("") / "plots.png")
        self.message.content = f"plots written to `{out}`"

    # -- recording (``lab.app.record_panel``) ---------------------------------------------
    @property
    def recorder(self) -> Recorder | None:
        return self.record.recorder

    def _toggle_recording(self) -> None:
        if self.recorder is None:
            self._start_recording(Path(self.record.path.value))
        else:
            self._stop_recording()

    def _start_recording(self, path: Path) -> None:
        self.record.start(path, self.sim, self._scales(), self.twin, OFFSET_W)

    def _stop_recording(self, wait: bool = False) -> None:
        self.record.stop(wait)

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
        debt = 0.0  # physics steps owed to real time (carries the fraction between frames)
        while self.running:
            t0 = time.perf_counter()
            self._drain()
            self.task_panel.tick(self.sims())
            debt += in_range(self.simp.speed) * dt_frame / self.sim.model.opt.timestep
            steps = int(debt)
            debt -= steps
            stepped = 0  # physics steps simulated this frame
            if (not self.simp.pause.value and steps > 0) or self.step_once:
                self.step_once = False
                stepped = max(steps, 1)
                for sim in self.sims():  # lockstep
                    sim.step(stepped)
                if any(sim.diverged for sim in self.sims()):
                    self.status.content = "**simulation diverged**: press Reset"
                    self.simp.pause.value = True
                if self.recorder is not None:
                    self.recorder.log()
            self._stream()
            if self.frames % 3 == 0:
                self.plots.update(self.sim, self.twin)
                if self.twin is not None:
                    self.compare.table.content = compare_table(self.compare_rows())
            if self.frames % 30 == 0 and self.record.scene_jobs:
                self.record.poll()
            self.frames += 1
            if self.simp.follow.value:
                origin, _ = self.sim.base_frame()
                for c in self.server.get_clients().values():
                    c.camera.look_at = tuple(origin)
            busy = time.perf_counter() - t0
            self.simp.show(self.sim, stepped * self.sim.model.opt.timestep, busy, dt_frame)
            if self.frames % 3 == 0:
                self.ee_text.content = ee_text(self.sim)
                self.task_panel.text.content = progress_text(self.sim, self.task_panel.demo)
            if not self.sim.diverged:
                fallen = " (fallen: press Reset)" if self.sim.fallen else ""
                self.status.content = (
                    f"arm **{self.sim.arm}** on **{self.sim.scene}**, "
                    f"policy *{self.sim.policy_name}*{fallen}"
                )
            time.sleep(max(0.0, dt_frame - busy))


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
        viewer.record.wait()
        viewer.sim.close()
        if viewer.twin is not None:
            viewer.twin.close()
        viewer.server.stop()
