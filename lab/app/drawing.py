"""Scene drawing shared by the live viewer and the recordings' scenes
(``lab.app.reconstruct``): the terrain as a mesh and the wrench arrows. No GUI here."""

from __future__ import annotations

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
ARROW_SCALE = 0.004  # default arrow length per N (forces) and per Nm (torques), m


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
