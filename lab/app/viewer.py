"""viser front end of the lab: ALMA live in the browser.

The sim loop owns ``AlmaSim``; GUI callbacks only put closures on a queue that the loop
drains between frames, so several browser tabs can drive one robot and their changes are
serialised. Each frame streams body poses, the predicted and measured wrench arrows, the
planned end-effector path and the plots inside ``server.atomic()``.
"""

from __future__ import annotations

import json
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
import viser
import viser.uplot
from trimesh.visual import ColorVisuals

from lab.app.recording import SignalLog
from lab.app.sim import AlmaSim
from lab.robot import ARM_CONFIGS
from lab.robot.meshes import body_meshes
from lab.terrain import available_scenes

HORIZON_COLORS = np.array(  # force arrows, t+0 (dark) ... t+0.8 s (light)
    [[200, 30, 30], [220, 80, 40], [235, 130, 60], [245, 175, 90], [250, 210, 130]]
)
TORQUE_COLORS = np.array(
    [[40, 60, 200], [70, 100, 215], [100, 140, 230], [140, 175, 240], [180, 205, 250]]
)
MEASURED_COLOR = np.array([20, 160, 60])
ARROW_SCALE = 0.004  # default arrow length per N (forces) and per Nm (torques), m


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


def terrain_mesh(hf) -> trimesh.Trimesh:
    """The heightfield as a triangle mesh in world coordinates (MuJoCo's diagonals)."""
    ny, nx = hf.heights.shape
    (x0, x1), (y0, y1) = hf.bounds_xy
    xs, ys = np.linspace(x0, x1, nx), np.linspace(y0, y1, ny)
    X, Y = np.meshgrid(xs, ys)
    verts = np.stack([X.ravel(), Y.ravel(), hf.heights.ravel()], axis=-1)
    i, j = np.meshgrid(np.arange(ny - 1), np.arange(nx - 1), indexing="ij")
    v00 = (i * nx + j).ravel()
    v01, v10, v11 = v00 + 1, v00 + nx, v00 + nx + 1
    faces = np.concatenate([np.stack([v00, v01, v11], -1), np.stack([v00, v11, v10], -1)])
    mesh = trimesh.Trimesh(verts, faces, process=False)
    shade = np.clip(0.55 + 0.8 * (verts[:, 2] - verts[:, 2].min()), 0, 1)
    colors = np.stack([0.45 * shade, 0.55 * shade, 0.45 * shade, np.ones_like(shade)], -1)
    mesh.visual = ColorVisuals(mesh, vertex_colors=(colors * 255).astype(np.uint8))
    return mesh


def wrench_arrows(
    origin: np.ndarray, R: np.ndarray, wrench_b: np.ndarray, f_scale: float, t_scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """Arrow segments (2H, 2, 3) and colours for H predicted wrenches (H, 6) (base frame):
    forces from the base origin, torques (right-hand axis) from a point 0.25 m above it."""
    H = wrench_b.shape[0]
    f_w = wrench_b[:, 0:3] @ R.T * f_scale
    t_w = wrench_b[:, 3:6] @ R.T * t_scale
    top = origin + R[:, 2] * 0.25
    pts = np.zeros((2 * H, 2, 3))
    pts[:H, 0], pts[:H, 1] = origin, origin + f_w
    pts[H:, 0], pts[H:, 1] = top, top + t_w
    cols = np.concatenate([HORIZON_COLORS[:H], TORQUE_COLORS[:H]])
    # viser needs non-degenerate arrows
    short = np.linalg.norm(pts[:, 1] - pts[:, 0], axis=-1) < 1e-4
    pts[short, 1] += 1e-4
    return pts, cols


def draw_wrench(
    scene,
    origin: np.ndarray,
    R: np.ndarray,
    pred_b: np.ndarray,
    meas_b: np.ndarray | None,
    f_scale: float,
    t_scale: float,
) -> None:
    """Draw the predicted wrenches (H, 6) and the measured one (6,) or None, base frame,
    as the arrows ``/wrench`` of ``scene`` (the live viewer and recording replays)."""
    pts, cols = wrench_arrows(origin, R, pred_b, f_scale, t_scale)
    if meas_b is not None:
        meas = meas_b[0:3] @ R.T * f_scale
        off = origin + R[:, 1] * 0.05
        pts = np.concatenate([pts, np.array([[off, off + meas + 1e-4]])])
        cols = np.concatenate([cols, MEASURED_COLOR[None]])
    scene.add_arrows("/wrench", pts, cols, shaft_radius=0.008, head_radius=0.02, head_length=0.04)


class LabViewer:
    def __init__(self, cfg: ViewerConfig):
        self.cfg = cfg
        self.sim = AlmaSim(cfg.arm, cfg.scene, cfg.policy)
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
        self.history: deque[np.ndarray] = deque(maxlen=300)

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
            with gui.add_folder("Policy"):
                self.policy_dd = gui.add_dropdown(
                    "variant", self.sim.policy_names(), initial_value=self.sim.policy_name
                )
                self.policy_text = gui.add_markdown("")

                @self.policy_dd.on_update
                def _(_) -> None:
                    name = self.policy_dd.value
                    self._enqueue(lambda: self._set_policy(name))

            with gui.add_folder("Arm"):
                arms = [a for a in ARM_CONFIGS if a != "none"]
                self.arm_dd = gui.add_dropdown("configuration", arms, initial_value=self.cfg.arm)
                self.arm_text = gui.add_markdown(self._arm_text(self.cfg.arm))
                self.target_text = gui.add_markdown(
                    "drag the gizmo to move the end-effector target"
                )

                @self.arm_dd.on_update
                def _(_) -> None:
                    name = self.arm_dd.value
                    self._enqueue(lambda: self._set_arm(name))

            with gui.add_folder("Base"):
                self.manual = gui.add_checkbox("manual command (overrides the MPC)", False)
                self.v_x = gui.add_slider("v_x (m/s)", -0.5, 0.5, 0.05, 0.0)
                self.v_y = gui.add_slider("v_y (m/s)", -0.5, 0.5, 0.05, 0.0)
                self.w_z = gui.add_slider("w_z (rad/s)", -0.5, 0.5, 0.05, 0.0)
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
                self.push_dir = gui.add_slider(
                    "direction (deg, base frame)", -180.0, 180.0, 5.0, 90.0
                )
                self.push_dur = gui.add_slider("duration (s)", 0.1, 3.0, 0.1, 1.0)
                self.push_ann = gui.add_slider("announced ahead (s)", 0.0, 1.0, 0.1, 1.0)
                btn = gui.add_button("Push")
                btn.on_click(lambda _: self._enqueue(self._push))

        with tabs.add_tab("Wrench"):
            gui.add_markdown(
                "Arrows at the base: predicted force at t+0 ... t+0.8 s (red, dark to light), "
                "predicted torque (blue, right-hand axis, above the base), measured arm "
                "force (green)."
            )
            self.f_scale = gui.add_slider("force scale (m/N)", 0.001, 0.02, 0.001, ARROW_SCALE)
            self.t_scale = gui.add_slider("torque scale (m/Nm)", 0.001, 0.02, 0.001, ARROW_SCALE)
            self.occ = [
                gui.add_checkbox(f"occlude t+{h:.1f} s", False) for h in (0, 0.2, 0.4, 0.6, 0.8)
            ]
            for h in self.occ:
                h.on_update(lambda _: self._enqueue(self._apply_occlusion))
            self.show_contacts = gui.add_checkbox("show contact forces", False)

        with tabs.add_tab("Sim"):
            self.pause = gui.add_checkbox("pause", False)
            step = gui.add_button("step (one frame)")
            step.on_click(lambda _: setattr(self, "step_once", True))
            self.speed_sl = gui.add_slider("speed", 0.1, 2.0, 0.1, 1.0)
            self.speed_sl.on_update(lambda _: setattr(self, "speed", float(self.speed_sl.value)))
            self.follow = gui.add_checkbox("camera follows the robot", False)
            self.rtf = gui.add_markdown("real-time factor: -")
            self.timing = gui.add_markdown("")
            self.falls_md = gui.add_markdown("falls since reset: 0")

        with tabs.add_tab("Plots"):
            U = viser.uplot
            x = np.zeros(1)
            t_series = U.Series(label="t")
            self.plot_tilt = gui.add_uplot(
                (x, x, x),
                (t_series, U.Series(label="tilt (deg)", stroke="red"),
                 U.Series(label="roll/pitch rate (rad/s)", stroke="blue")),
                title="base tilt and roll/pitch rate", aspect=2.0,
            )  # fmt: skip
            self.plot_vel = gui.add_uplot(
                (x, x, x),
                (t_series, U.Series(label="|v - v_cmd| (m/s)", stroke="green"),
                 U.Series(label="MPC solve (ms)", stroke="gray")),
                title="velocity tracking error and MPC time", aspect=2.0,
            )  # fmt: skip
            names = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")
            colors = ("red", "orange", "brown", "blue", "navy", "purple")
            pred = [
                U.Series(label=f"{n} pred", stroke=c) for n, c in zip(names, colors, strict=True)
            ]
            meas = [
                U.Series(label=f"{n} meas", stroke=c, dash=(4.0, 4.0))
                for n, c in zip(names, colors, strict=True)
            ]
            self.plot_w = gui.add_uplot(
                (x,) * 13,
                (t_series, *pred, *meas),
                title="arm wrench on the base: predicted (t+0) vs measured",
                aspect=1.5,
            )
            export = gui.add_button("export plots (PNG)")
            export.on_click(lambda _: self._enqueue(self._export_plots))

        with tabs.add_tab("Record"):
            self.rec_path = gui.add_text("path", "recordings/session")
            self.rec_btn = gui.add_button("Start recording")
            self.rec_text = gui.add_markdown("not recording")

            @self.rec_btn.on_click
            def _(_) -> None:
                self._enqueue(self._toggle_recording)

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
        self.policy_text.content = "" if self.sim.policy is None else str(self.sim.policy.path)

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
            self.sim.set_manual_command(np.array([self.v_x.value, self.v_y.value, self.w_z.value]))
        else:
            self.sim.set_manual_command(None)

    def _apply_occlusion(self) -> None:
        self.sim.set_occlusion(np.array([h.value for h in self.occ]))

    def _push(self) -> None:
        _, R = self.sim.base_frame()
        a = np.radians(self.push_dir.value)
        f_b = np.array([np.cos(a), np.sin(a), 0.0]) * self.push_force.value
        self.sim.start_push(
            R @ f_b,
            self.push_dur.value,
            announce_s=self.push_ann.value,
            delay_s=self.push_ann.value,
        )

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

    def _draw_overlays(self) -> None:
        sc, sim = self.server.scene, self.sim
        origin, R = sim.base_frame()
        draw_wrench(sc, origin, R, sim.wrench_pred_b, sim.wrench_meas_b,
                    self.f_scale.value, self.t_scale.value)  # fmt: skip
        if sim.plan is not None:
            ee = sim.plan.ee_w
            if np.all(np.isfinite(ee)):
                seg = np.stack([ee[:-1], ee[1:]], axis=1)
                sc.add_line_segments("/plan", seg, (250, 140, 0), thickness=0.006)
        self.reach.position = tuple(sim.target_w)
        if self.show_contacts.value:
            s = sim.loco.state(sim.data)
            f = s.foot_force_w[0] * self.f_scale.value
            p0 = s.foot_pos_w[0]
            self._contacts = sc.add_arrows(
                "/contacts", np.stack([p0, p0 + f + 1e-4], 1), (90, 90, 90),
                shaft_radius=0.006, head_radius=0.015, head_length=0.03,
            )  # fmt: skip
        else:
            handle = getattr(self, "_contacts", None)
            if handle is not None:
                handle.remove()
                self._contacts = None

    def _stream(self) -> None:
        pos, quat = self.sim.body_poses()
        with self.server.atomic():
            for bid, h in self.handles.items():
                h.position = pos[bid]
                h.wxyz = quat[bid]
            if hasattr(self, "gizmo"):
                self._draw_overlays()

    def _update_plots(self) -> None:
        sim = self.sim
        _, R = sim.base_frame()
        tilt = np.degrees(np.arccos(np.clip(R[2, 2], -1, 1)))
        w = sim.data.qvel[3:6]
        s = sim.loco.state(sim.data)
        verr = float(np.linalg.norm(sim.command[0:2] - s.lin_vel_b[0, 0:2]))
        self.history.append(
            np.concatenate([[sim.time, tilt, np.linalg.norm(w[0:2]), verr, sim.stats.mpc_ms],
                            sim.wrench_pred_b[0], sim.wrench_meas_b])
        )  # fmt: skip
        h = np.array(self.history)
        t = h[:, 0]
        self.plot_tilt.data = (t, h[:, 1], h[:, 2])
        self.plot_vel.data = (t, h[:, 3], h[:, 4])
        self.plot_w.data = (t, *[h[:, 5 + k] for k in range(12)])

    def _export_plots(self) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        h = np.array(self.history)
        if h.size == 0:
            raise ValueError("nothing to export yet")
        fig, ax = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
        ax[0].plot(h[:, 0], h[:, 1], label="tilt (deg)")
        ax[0].plot(h[:, 0], h[:, 2], label="roll/pitch rate (rad/s)")
        ax[1].plot(h[:, 0], h[:, 3], label="|v - v_cmd| (m/s)")
        ax[1].plot(h[:, 0], h[:, 4], label="MPC solve (ms)")
        for k, n in enumerate(("Fx", "Fy", "Fz")):
            ax[2].plot(h[:, 0], h[:, 5 + k], label=f"{n} predicted")
            ax[2].plot(h[:, 0], h[:, 11 + k], "--", label=f"{n} measured")
        for a in ax:
            a.legend(fontsize=7)
        ax[2].set_xlabel("sim time (s)")
        out = Path(self.rec_path.value).with_suffix("") / "plots.png"
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=100)
        plt.close(fig)
        self.message.content = f"plots written to `{out}`"

    # -- recording ----------------------------------------------------------------------------
    def _toggle_recording(self) -> None:
        if self.recorder is None:
            self._start_recording(Path(self.rec_path.value))
        else:
            self._stop_recording()

    def _start_recording(self, path: Path) -> None:
        self.recorder = Recorder(path, self.server, self.sim)
        self.rec_btn.label = "Stop recording"
        self.rec_text.content = f"recording to `{path}`"

    def _stop_recording(self) -> None:
        if self.recorder is not None:
            path = self.recorder.path
            self.recorder.close()
            self.recorder = None
            self.rec_btn.label = "Start recording"
            self.rec_text.content = f"saved `{path}` (replay: `python app.py --replay {path}`)"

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
                    self.recorder.log(max(steps, 1) * self.sim.model.opt.timestep)
            self._stream()
            if frame % 3 == 0:
                self._update_plots()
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


class Recorder:
    """A recording directory: ``signals.mcap`` + ``scene.viser`` + ``meta.json``."""

    def __init__(
        self, path: Path, server: viser.ViserServer, sim: AlmaSim, rewrite_every_s: float = 5.0
    ):
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        self.sim, self.server = sim, server
        self.signals = SignalLog(self.path / "signals.mcap")
        self.scene = server.get_scene_serializer()
        self._events_seen = len(sim.stats.events)
        meta = {"arm": sim.arm, "scene": sim.scene, "policy": sim.policy_name,
                "started": time.strftime("%Y-%m-%dT%H:%M:%S"), "sim_time": sim.time}  # fmt: skip
        (self.path / "meta.json").write_text(json.dumps(meta, indent=1))

    def log(self, dt_frame: float) -> None:
        sim, d = self.sim, self.sim.data
        t = sim.time
        st, L, b = sim.loco.state(d), sim.layout, sim.base_body
        self.signals.write(
            "/state", t, base_pos=d.xpos[b], base_quat_wxyz=d.xquat[b],
            base_lin_vel_world=st.lin_vel_w[0], base_ang_vel_base=st.ang_vel_b[0],
            q_legs=d.qpos[L.leg_q], q_arm=d.qpos[L.arm_q], qd_legs=d.qvel[L.leg_v],
            qd_arm=d.qvel[L.arm_v],
        )  # fmt: skip
        source = "manual" if sim.manual_command is not None else "mpc"
        self.signals.write(
            "/command", t, v_x=sim.command[0], v_y=sim.command[1], w_z=sim.command[2],
            source=source,
        )  # fmt: skip
        self.signals.write(
            "/target", t, ee_target_world=sim.target_w, asked=sim.target_asked_w, ee_world=sim.ee_w
        )
        self.signals.write("/wrench/predicted", t, horizons=[0.0, 0.2, 0.4, 0.6, 0.8],
                           wrench_base=sim.wrench_pred_b)  # fmt: skip
        self.signals.write("/wrench/measured", t, wrench_base=sim.wrench_meas_b)
        self.signals.write("/mpc", t, solve_ms=sim.stats.mpc_ms, status=sim.stats.mpc_status)
        for te, kind, detail in sim.stats.events[self._events_seen :]:
            self.signals.write("/event", te, kind=kind, detail=detail)
        self._events_seen = len(sim.stats.events)
        self.scene.insert_sleep(dt_frame)

    def close(self) -> None:
        """Finish the signal log and write the scene (viser serialises a scene once)."""
        self.signals.close()
        tmp = self.path / "scene.viser.tmp"
        tmp.write_bytes(self.scene.serialize())
        tmp.replace(self.path / "scene.viser")


def run(cfg: ViewerConfig) -> None:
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
        viewer._stop_recording()  # the sim thread is done: safe to finish the files here
        viewer.server.stop()
