"""The end-effector target the MPC plans for, made safe around the current base.

Each row of the (K+1, 3) world target is, in order: replaced when not finite (``fill``);
lifted to at least ``floor_z`` (the flat-ground estimate ``p_z - h_des`` plus a clearance);
taken into the base frame ``p_b = R^T (p - b)``; clamped into the workspace
(``Workspace.clamp_base``: the shoulder's shell, its outer radius grown by ``extra`` for a
base that may walk, and out of the trunk box); and taken back, ``b + R p_b``. Every step
moves a point towards the shoulder or up, never below the floor.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from lab.control.workspace import Workspace
from lab.robot.spatial import rpy_to_matrix


def prepare_target(
    workspace: Workspace,
    b: np.ndarray,
    target_w: Any,
    K: int,
    floor_z: float,
    extra: float,
    fill: Callable[[], np.ndarray],
) -> tuple[np.ndarray, float, bool]:
    """The (K+1, 3) target (module docstring) for a target ``(3,)`` held over the horizon
    or ``(K+1, 3)``, from the base pose ``b`` (6,). Returns it, the distance asked -> used
    at ``t0`` (0 when the asked point was not finite) and whether anything changed."""
    point = prepare_point(workspace, b, target_w, K, floor_z, extra)
    if point is not None:
        return point
    try:
        tg = np.array(target_w, dtype=float)
        if tg.shape == (3,):
            tg = np.repeat(tg[None, :], K + 1, axis=0)
        elif tg.shape != (K + 1, 3):
            tg = np.full((K + 1, 3), np.nan)
    except (ValueError, TypeError):
        tg = np.full((K + 1, 3), np.nan)
    asked0 = tg[0].copy()
    finite = np.isfinite(tg).all(axis=1)
    adjusted = not bool(finite.all())
    if adjusted:
        tg[~finite] = fill()[~finite]
    lifted = tg.copy()
    lifted[:, 2] = np.maximum(lifted[:, 2], floor_z)
    R = rpy_to_matrix(b[3:6])
    p_b = (lifted - b[0:3]) @ R
    out = b[0:3] + workspace.clamp_base(p_b, extra) @ R.T
    moved = float(np.abs(out - tg).max())
    adjusted = adjusted or moved > 1e-9
    err = float(np.linalg.norm(out[0] - asked0)) if np.isfinite(asked0).all() else 0.0
    return out, err, adjusted


def prepare_point(workspace: Workspace, b: np.ndarray, target_w: Any, K: int, floor_z: float,
                  extra: float) -> tuple[np.ndarray, float, bool] | None:  # fmt: skip
    """``prepare_target`` of one finite point held over the horizon (the usual tick: a
    dragged gizmo), in plain floats (``Workspace.clamp_point``); None for anything else
    (then the array path runs)."""
    if (
        not isinstance(target_w, np.ndarray)
        or target_w.shape != (3,)
        or target_w.dtype.kind not in "fiu"
    ):
        return None
    px, py, pz = (float(v) for v in target_w)
    if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)):
        return None
    bx, by, bz, roll, pitch, yaw = (float(v) for v in b)
    lz = max(pz, floor_z)
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    R = (
        (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        (-sp, cp * sr, cp * cr),
    )  # rpy_to_matrix
    d = (px - bx, py - by, lz - bz)
    p_b = [d[0] * R[0][j] + d[1] * R[1][j] + d[2] * R[2][j] for j in range(3)]
    c = workspace.clamp_point(p_b[0], p_b[1], p_b[2], extra)
    out = [
        base + R[i][0] * c[0] + R[i][1] * c[1] + R[i][2] * c[2]
        for i, base in enumerate((bx, by, bz))
    ]
    moved = max(abs(out[0] - px), abs(out[1] - py), abs(out[2] - pz))
    err = math.hypot(out[0] - px, out[1] - py, out[2] - pz)
    return np.tile(np.array(out), (K + 1, 1)), err, moved > 1e-9


def point_at_t0(target_w: Any) -> np.ndarray | None:
    """The first point of a target (3,) or (K+1, 3); None when it is not finite."""
    try:
        tg = np.asarray(target_w, dtype=float)
    except (ValueError, TypeError):
        return None
    p = tg if tg.shape == (3,) else tg[0] if tg.ndim == 2 and tg.shape[1:] == (3,) else None
    return p.copy() if p is not None and np.all(np.isfinite(p)) else None
