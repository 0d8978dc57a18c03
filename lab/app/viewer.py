"""viser front end of the lab: ALMA live in the browser.

The sim loop owns ``AlmaSim``; GUI callbacks only put closures on a queue that the loop
drains between physics steps, so several browser tabs can drive one robot safely. Each
frame streams body poses inside ``server.atomic()``.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import trimesh
import viser
from trimesh.visual import ColorVisuals

from lab.app.sim import AlmaSim
from lab.robot import ARM_CONFIGS
from lab.robot.meshes import body_meshes
from lab.terrain import available_scenes


@dataclass
class ViewerConfig:
    host: str = "0.0.0.0"
    port: int = 8080
    arm: str = "heavy"
    scene: str = "flat"
    fps: float = 30.0
    use_meshes: bool = True
    policy: str | None = None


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


class LabViewer:
    def __init__(self, cfg: ViewerConfig):
        self.cfg = cfg
        self.sim = AlmaSim(cfg.arm, cfg.scene, cfg.policy)
        self.commands: queue.Queue[Callable[[], None]] = queue.Queue()
        self.server = viser.ViserServer(host=cfg.host, port=cfg.port, label="ALMA Lab")
        self.server.scene.set_up_direction("+z")
        self.server.scene.configure_environment_map(hdri=None)
        self.running = True

        @self.server.on_client_connect
        def _(client: viser.ClientHandle) -> None:
            client.camera.position = (1.6, -2.2, 1.3)
            client.camera.look_at = (0.2, 0.0, 0.45)
            client.camera.up_direction = (0.0, 0.0, 1.0)

        self._build_gui()
        self._build_scene()

    # -- GUI ------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.add_markdown("**ALMA Lab**: ANYmal C + DynaArm-like arm in MuJoCo (Ma et al. 2022)")
        self.status = gui.add_markdown("starting ...")
        with gui.add_folder("Policy"):
            self.policy_dd = gui.add_dropdown(
                "variant", self.sim.policy_names(), initial_value=self.sim.policy_name
            )
            self.policy_text = gui.add_markdown("")

            @self.policy_dd.on_update
            def _(_) -> None:
                name = self.policy_dd.value
                self.commands.put(lambda: self._set_policy(name))

        with gui.add_folder("Arm"):
            arms = [a for a in ARM_CONFIGS if a != "none"]
            self.arm_dd = gui.add_dropdown("configuration", arms, initial_value=self.cfg.arm)
            self.arm_text = gui.add_markdown(self._arm_text(self.cfg.arm))

            @self.arm_dd.on_update
            def _(_) -> None:
                name = self.arm_dd.value
                self.commands.put(lambda: self._set_arm(name))

        with gui.add_folder("Push"):
            self.push_force = gui.add_slider("force (N)", 0.0, 300.0, 10.0, 100.0)
            self.push_dir = gui.add_slider("direction (deg)", -180.0, 180.0, 5.0, 90.0)
            self.push_dur = gui.add_slider("duration (s)", 0.1, 3.0, 0.1, 1.0)
            btn = gui.add_button("Push")

            @btn.on_click
            def _(_) -> None:
                f, a, t = (
                    self.push_force.value,
                    np.radians(self.push_dir.value),
                    self.push_dur.value,
                )
                force = np.array([f * np.cos(a), f * np.sin(a), 0.0])
                self.commands.put(lambda: self.sim.start_push(force, t))

        with gui.add_folder("Base"):
            self.v_x = gui.add_slider("v_x (m/s)", -0.5, 0.5, 0.05, 0.0)
            self.v_y = gui.add_slider("v_y (m/s)", -0.5, 0.5, 0.05, 0.0)
            self.w_z = gui.add_slider("w_z (rad/s)", -0.5, 0.5, 0.05, 0.0)
            for h in (self.v_x, self.v_y, self.w_z):

                @h.on_update
                def _(_) -> None:
                    v = (self.v_x.value, self.v_y.value, self.w_z.value)
                    self.commands.put(lambda: self.sim.set_command(*v))

            self.scene_dd = gui.add_dropdown(
                "terrain", available_scenes(), initial_value=self.cfg.scene
            )

            @self.scene_dd.on_update
            def _(_) -> None:
                name = self.scene_dd.value
                self.commands.put(lambda: self._set_scene(name))

            reset = gui.add_button("Reset")

            @reset.on_click
            def _(_) -> None:
                self.commands.put(self.sim.reset)

        with gui.add_folder("Sim"):
            self.pause = gui.add_checkbox("pause", False)
            self.rtf = gui.add_markdown("real-time factor: -")

    @staticmethod
    def _arm_text(name: str) -> str:
        cfg = ARM_CONFIGS.get(name)
        return cfg.description if cfg is not None else ""

    def _set_policy(self, name: str) -> None:
        try:
            self.sim.set_policy(name)
        except ValueError as e:
            self.policy_dd.value = self.sim.policy_name  # the previous one keeps running
            raise ValueError(f"policy not switched, {self.sim.policy_name!r} kept: {e}") from e
        desc = "" if self.sim.policy is None else str(self.sim.policy.path)
        self.policy_text.content = desc

    def _set_arm(self, name: str) -> None:
        self.sim.set_arm(name)
        self.arm_text.content = self._arm_text(name)
        self._build_robot()

    def _set_scene(self, name: str) -> None:
        self.sim.set_scene(name)
        self._build_scene()

    # -- scene ----------------------------------------------------------------------------
    def _build_scene(self) -> None:
        sc = self.server.scene
        if self.sim.terrain is None:
            sc.add_grid("/ground", width=20.0, height=20.0, plane_opacity=0.6,
                        plane_color=(200, 210, 200))  # fmt: skip
        else:
            sc.add_mesh_trimesh("/ground", terrain_mesh(self.sim.terrain))
        self._build_robot()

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

    def _stream(self) -> None:
        pos, quat = self.sim.body_poses()
        with self.server.atomic():
            for bid, h in self.handles.items():
                h.position = pos[bid]
                h.wxyz = quat[bid]

    # -- loop -----------------------------------------------------------------------------
    def _drain(self) -> None:
        while True:
            try:
                cmd = self.commands.get_nowait()
            except queue.Empty:
                return
            try:
                cmd()
            except ValueError as e:  # bad input: say so, keep running
                self.status.content = f"**rejected:** {e}"

    def loop(self) -> None:
        dt_frame = 1.0 / self.cfg.fps
        steps = max(1, round(dt_frame / self.sim.model.opt.timestep))
        while self.running:
            t0 = time.perf_counter()
            self._drain()
            if not self.pause.value:
                self.sim.step(steps)
                if self.sim.diverged:
                    self.status.content = "**simulation diverged**: press Reset"
                    self.pause.value = True
            self._stream()
            busy = time.perf_counter() - t0
            rtf = steps * self.sim.model.opt.timestep / max(busy, dt_frame)
            self.rtf.content = f"real-time factor: {rtf:.2f}  (t = {self.sim.time:.1f} s)"
            if not self.sim.diverged:
                fallen = " (fallen: press Reset)" if self.sim.fallen else ""
                self.status.content = (
                    f"arm **{self.sim.arm}** on **{self.sim.scene}**, "
                    f"policy *{self.sim.policy_name}*{fallen}"
                )
            time.sleep(max(0.0, dt_frame - busy))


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
        viewer.server.stop()
