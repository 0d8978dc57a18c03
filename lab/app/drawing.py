"""Scene drawing shared by the live viewer and the recordings' scenes
(``lab.recording.reconstruct``): the terrain as a mesh and the wrench arrows. No GUI here."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import trimesh
from trimesh.visual import ColorVisuals

HORIZON_COLORS = np.array(  # force arrows, t+0 (dark) ... t+0.8 s (light)
    [[200, 30, 30], [220, 80, 40], [235, 130, 60], [245, 175, 90], [250, 210, 130]]
)
TORQUE_COLORS = np.array(
    [[40, 60, 200], [70, 100, 215], [100, 140, 230], [140, 175, 240], [180, 205, 250]]
)
MEASURED_COLOR = np.array([20, 160, 60])
DECODED_COLOR = np.array([170, 60, 200])  # a student's decoded external force
ARROW_SCALE = 0.004  # default arrow length per N (forces) and per Nm (torques), m


def legend_html(items: list[tuple[tuple[np.ndarray, ...], str]]) -> str:
    """An HTML legend: per item, a swatch of each of its colours (RGB 0-255) drawn by
    the page as a coloured box (no font needed, unlike emoji squares), then its text."""

    def swatch(c: np.ndarray) -> str:
        r, g, b = (int(v) for v in c)
        box = "display:inline-block;width:0.9em;height:0.9em;vertical-align:-0.1em"
        return f'<span style="{box};margin-right:1px;background:rgb({r},{g},{b})"></span>'

    rows = [
        f'<div style="margin:2px 0">{"".join(swatch(c) for c in cols)}&nbsp;{text}</div>'
        for cols, text in items
    ]
    return '<div style="font-size:0.85em">' + "".join(rows) + "</div>"


TERRAIN_MAX_VERTICES = 100_000  # what the browser is sent (the physics keeps every sample)


def add_ground(scene, name: str, hf, position=(0.0, 0.0, 0.0), grid: bool = True):
    """The ground node ``name`` of ``scene``: heightfield ``hf``'s mesh (``terrain_mesh``,
    casting no shadow: a shadow pass would draw it again every frame) at ``position``, or,
    for flat ground (``hf`` None), a 20 m grid when ``grid``. Returns (the node or None,
    the triangles the mesh adds to each frame: 0 for the grid)."""
    if hf is None:
        if not grid:
            return None, 0
        node = scene.add_grid(name, width=20.0, height=20.0, plane_opacity=0.6,
                              plane_color=(200, 210, 200))  # fmt: skip
        return node, 0
    mesh = terrain_mesh(hf)
    node = scene.add_mesh_trimesh(name, mesh, position=tuple(position), cast_shadow=False)
    return node, len(mesh.faces)


def terrain_mesh(hf, max_vertices: int = TERRAIN_MAX_VERTICES) -> trimesh.Trimesh:
    """The heightfield as a triangle mesh in world coordinates (MuJoCo's diagonals). A
    grid of more than ``max_vertices`` samples is drawn from every k-th sample in x and y
    (the smallest k under the cap, the last row and column kept): the curriculum grid's
    1681 x 721 samples every 5 cm (1.2M vertices, 87 MB of mesh, more than headless
    chromium drew in two minutes) are drawn from 421 x 181 (every 20 cm, 5.5 MB)."""
    ny, nx = hf.heights.shape
    k = max(1, math.ceil(math.sqrt(nx * ny / max_vertices)))
    rows = np.unique(np.r_[np.arange(0, ny, k), ny - 1])
    cols = np.unique(np.r_[np.arange(0, nx, k), nx - 1])
    (x0, x1), (y0, y1) = hf.bounds_xy
    xs, ys = np.linspace(x0, x1, nx)[cols], np.linspace(y0, y1, ny)[rows]
    heights = hf.heights[np.ix_(rows, cols)]
    ny, nx = heights.shape
    X, Y = np.meshgrid(xs, ys)
    verts = np.stack([X.ravel(), Y.ravel(), heights.ravel()], axis=-1)
    i, j = np.meshgrid(np.arange(ny - 1), np.arange(nx - 1), indexing="ij")
    v00 = (i * nx + j).ravel()
    v01, v10, v11 = v00 + 1, v00 + nx, v00 + nx + 1
    faces = np.concatenate([np.stack([v00, v01, v11], -1), np.stack([v00, v11, v10], -1)])
    mesh = trimesh.Trimesh(verts, faces, process=False)
    shade = np.clip(0.55 + 0.8 * (verts[:, 2] - verts[:, 2].min()), 0, 1)
    colors = np.stack([0.45 * shade, 0.55 * shade, 0.45 * shade, np.ones_like(shade)], -1)
    mesh.visual = ColorVisuals(mesh, vertex_colors=(colors * 255).astype(np.uint8))
    return mesh


FORCE_ANCHOR_B = np.array([-0.15, 0.0, 0.5])  # m, base frame: above the rear of the trunk
TORQUE_ANCHOR_B = np.array([-0.55, 0.0, 0.5])  # m, base frame: behind the force anchor
SIDE_OFFSET_M = 0.06  # measured (left) and decoded (right) forces beside the predicted


def wrench_arrows(
    origin: np.ndarray, R: np.ndarray, wrench_b: np.ndarray, f_scale: float, t_scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """Arrow segments (2H, 2, 3) and colours for H predicted wrenches (H, 6) (base frame),
    drawn where the eye finds them rather than inside the trunk: forces from
    ``FORCE_ANCHOR_B``, torques (right-hand axis) from ``TORQUE_ANCHOR_B``, both half a
    metre above the base origin (a 100 N weight at the default scale ends on the trunk)."""
    H = wrench_b.shape[0]
    f_w = wrench_b[:, 0:3] @ R.T * f_scale
    t_w = wrench_b[:, 3:6] @ R.T * t_scale
    a_f, a_t = origin + R @ FORCE_ANCHOR_B, origin + R @ TORQUE_ANCHOR_B
    pts = np.zeros((2 * H, 2, 3))
    pts[:H, 0], pts[:H, 1] = a_f, a_f + f_w
    pts[H:, 0], pts[H:, 1] = a_t, a_t + t_w
    cols = np.concatenate([HORIZON_COLORS[:H], TORQUE_COLORS[:H]])
    # viser needs non-degenerate arrows
    short = np.linalg.norm(pts[:, 1] - pts[:, 0], axis=-1) < 1e-4
    pts[short, 1] += 1e-4
    return pts, cols


ARROW_STYLE = {"shaft_radius": 0.016, "head_radius": 0.04, "head_length": 0.08}  # m
PLAN_COLOR, PLAN_THICKNESS = (250, 140, 0), 0.006  # the plan's end-effector path; m


def wrench_segments(
    origin: np.ndarray,
    R: np.ndarray,
    pred_b: np.ndarray,
    meas_b: np.ndarray | None,
    f_scale: float,
    t_scale: float,
    decoded_b: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """All arrows of the ``/wrench`` node (``wrench_overlay``) as segments (N, 2, 3) and
    colours (N, 3): the predicted wrenches (H, 6), then the measured and decoded forces
    (each (6,), base frame; None or non-finite: left out) ``SIDE_OFFSET_M`` to the left
    and right of the predicted ones, so none hides another."""
    pts, cols = wrench_arrows(origin, R, pred_b, f_scale, t_scale)
    for w, side, color in ((meas_b, 1.0, MEASURED_COLOR), (decoded_b, -1.0, DECODED_COLOR)):
        if w is None or not np.all(np.isfinite(w[0:3])):
            continue
        f = w[0:3] @ R.T * f_scale
        off = origin + R @ FORCE_ANCHOR_B + R[:, 1] * SIDE_OFFSET_M * side
        pts = np.concatenate([pts, np.array([[off, off + f + 1e-4]])])
        cols = np.concatenate([cols, color[None]])
    return pts, cols


class Overlay:
    """A scene node redrawn every frame (arrows or line segments): ``add(points, colors,
    visible)`` creates it once, later frames only assign its ``points``, ``colors`` and
    ``visible``. It is created again when its number of elements changes or it was removed
    (a scene reset). Creating a viser node costs milliseconds (each new handle evaluates
    its props' type hints); assigning a prop queues one small message."""

    def __init__(self, add: Callable[[np.ndarray, np.ndarray, bool], Any]) -> None:
        self.add, self.handle, self.count = add, None, -1

    def draw(self, points: np.ndarray, colors: np.ndarray, visible: bool = True) -> Any:
        """Show ``points`` (N, 2, 3) with ``colors`` ((N, 3) arrows, (N, 2, 3) segments,
        or (3,)); returns the node's handle."""
        pts = np.asarray(points, dtype=np.float32)
        cols = np.asarray(colors).astype(np.uint8)
        h = self.handle
        if h is not None and self.count == pts.shape[0]:
            try:
                h.points, h.colors, h.visible = pts, cols, visible
                return h
            except RuntimeError:  # removed with the scene: draw it again
                pass
        self.handle, self.count = self.add(pts, cols, visible), pts.shape[0]
        return self.handle

    def remove(self) -> None:
        """Take the node out of the scene (the next ``draw`` creates it again)."""
        if self.handle is not None:
            try:
                self.handle.remove()
            except RuntimeError:
                pass
        self.handle, self.count = None, -1


def wrench_overlay(scene, name: str = "/wrench") -> Overlay:
    """The ``name`` arrows of ``scene`` (the points and colours of ``wrench_segments``,
    ``ARROW_STYLE``) as an ``Overlay``."""
    return Overlay(lambda p, c, v: scene.add_arrows(name, p, c, visible=v, **ARROW_STYLE))


class RobotOverlays:
    """The per-frame nodes of a robot: its wrench arrows, the plan's end-effector path and
    the feet's contact forces, created on first use and then updated in place."""

    def __init__(self, scene) -> None:
        sc = scene
        self.wrench = wrench_overlay(sc)
        self.plan = Overlay(lambda p, c, v: sc.add_line_segments(
            "/plan", p, c, thickness=PLAN_THICKNESS, visible=v))  # fmt: skip
        self.contacts = Overlay(lambda p, c, v: sc.add_arrows(
            "/contacts", p, c, visible=v, shaft_radius=0.006, head_radius=0.015,
            head_length=0.03))  # fmt: skip

    def draw(self, sim, scales: tuple[float, float], show_wrench: bool,
             show_contacts: bool) -> None:  # fmt: skip
        """Draw ``sim`` (an ``AlmaSim``) at arrow ``scales`` (m/N, m/Nm)."""
        origin, R = sim.base_frame()
        pts, cols = wrench_segments(origin, R, sim.wrench_pred_b, sim.wrench_meas_b,
                                    *scales, sim.wrench_decoded_b)  # fmt: skip
        self.wrench.draw(pts, cols, show_wrench)
        if sim.plan is not None:
            ee = sim.plan.ee_w
            if np.all(np.isfinite(ee)):
                seg = np.stack([ee[:-1], ee[1:]], axis=1)
                self.plan.draw(seg, np.broadcast_to(np.array(PLAN_COLOR), seg.shape))
        if show_contacts:
            s = sim.loco.state(sim.data)
            p0 = s.foot_pos_w[0]
            f = s.foot_force_w[0] * scales[0]
            self.contacts.draw(np.stack([p0, p0 + f + 1e-4], 1), np.full((4, 3), 90))
        else:
            self.contacts.remove()


def object_meshes(model, robot_body: int) -> dict[int, tuple[str, trimesh.Trimesh]]:
    """A mesh per body of ``model`` outside the robot's tree (the tasks' objects: bodies
    whose root is not ``robot_body``'s), in the body's frame, from its box, sphere and
    capsule geoms coloured by their ``rgba``: ``{body id: (name, mesh)}``."""
    import mujoco

    root = model.body_rootid[robot_body]
    out = {}
    for b in range(1, model.nbody):
        if model.body_rootid[b] == root:
            continue
        parts = []
        for g in range(model.body_geomadr[b], model.body_geomadr[b] + model.body_geomnum[b]):
            kind, size = model.geom_type[g], model.geom_size[g]
            if kind == mujoco.mjtGeom.mjGEOM_BOX:
                m = trimesh.creation.box(extents=2.0 * size)
            elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
                m = trimesh.creation.icosphere(subdivisions=2, radius=size[0])
            elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
                m = trimesh.creation.capsule(height=2.0 * size[1], radius=size[0], count=[8, 8])
            else:
                continue
            T = np.eye(4)
            T[:3, :3] = trimesh.transformations.quaternion_matrix(model.geom_quat[g])[:3, :3]
            T[:3, 3] = model.geom_pos[g]
            m.apply_transform(T)
            m.visual = ColorVisuals(m, face_colors=(255 * model.geom_rgba[g]).astype(np.uint8))
            parts.append(m)
        if parts:
            out[b] = (model.body(b).name, trimesh.util.concatenate(parts))
    return out
