"""Frame changes for 6-D wrenches ``[fx, fy, fz, tx, ty, tz]`` (force first, then torque).

Two operations live here:

* Rotating a wrench between frames (world <-> base). Force and torque are free vectors
  under a pure rotation, each rotated separately: ``f_a = R_a_b f_b``, ``t_a = R_a_b t_b``
  (no lever arm, the reference point does not move). The policy observes the predicted
  wrench in the base frame at the current time (paper eq. 6): ``w_base = R_world_base^T
  w_world``.

* Moving the point a wrench acts about (:func:`wrench_to_com`). The paper applies the
  simulated wrench "to the geometric center of ANYmal's base" (Sec. III-C), and the
  deployed MPC predicts it at the arm's mount. MuJoCo's ``data.xfrc_applied[body]`` however
  is a world-frame force and torque acting at the body's centre of mass
  (``data.xipos[body]``), and ANYmal's base COM is not at its geometric centre. Writing the
  wrench unchanged into ``xfrc_applied`` therefore drops the moment ``r x f`` of the force
  about the COM and gives the base a wrong pitch/roll torque (tens of Nm for a 150 N load
  and a few cm of offset). :func:`wrench_to_com` adds it:

      f_com = f_p,      t_com = t_p + (p - c) x f_p,

  with ``p`` the application point and ``c`` the COM, both in the world frame. This is what
  ``mujoco.mj_applyFT`` does internally for a single body; the function here is vectorised
  over N environments and gives the 6-vector to store in ``xfrc_applied``.

All functions never modify their inputs and return new arrays: float64 numpy arrays, or
torch tensors of the inputs' dtype and device for tensor inputs (``lab.arrays``).
"""

from __future__ import annotations

import numpy as np

from lab.arrays import Array, empty, is_tensor, namespace
from lab.robot.spatial import cross

__all__ = [
    "rotate_wrench",
    "wrench_base_to_world",
    "wrench_to_com",
    "wrench_world_to_base",
]


def _as_wrench(wrench: Array, name: str) -> Array:
    arr = wrench if is_tensor(wrench) else np.asarray(wrench, dtype=np.float64)
    if arr.ndim < 1 or arr.shape[-1] != 6:
        raise ValueError(
            f"{name} must have shape (..., 6) = [fx, fy, fz, tx, ty, tz]; got shape {arr.shape}"
        )
    return arr


def _as_rotation(rotation: Array, name: str) -> Array:
    arr = rotation if is_tensor(rotation) else np.asarray(rotation, dtype=np.float64)
    if arr.ndim < 2 or arr.shape[-2:] != (3, 3):
        raise ValueError(f"{name} must have shape (..., 3, 3); got shape {arr.shape}")
    return arr


def rotate_wrench(R_a_b: Array, wrench_b: Array) -> Array:
    """Express a wrench given in frame b in frame a: ``f_a = R_a_b f_b``, ``t_a = R_a_b t_b``.

    ``R_a_b`` ``(*B, 3, 3)`` are rotation matrices whose columns are b's axes in frame a;
    ``wrench_b`` ``(*B, *E, 6)`` are wrenches in frame b, whose leading dims ``*B`` must equal
    the rotation's batch dims (one rotation per env, shared by the trailing dims ``*E``, e.g.
    the H horizons). Returns ``wrench_a``, ``(*B, *E, 6)``: same reference point, axes of
    frame a.
    """
    R = _as_rotation(R_a_b, "R_a_b")
    w = _as_wrench(wrench_b, "wrench_b")
    batch = R.shape[:-2]
    if w.shape[: len(batch)] != batch:
        raise ValueError(
            f"R_a_b batch shape {batch} must be a prefix of wrench_b batch shape "
            f"{w.shape[:-1]} (e.g. rotation (N, 3, 3) with wrench (N, 6) or (N, H, 6))"
        )
    # Row-vector form v_a^T = v_b^T R_a_b^T: stack all force and torque 3-vectors of one
    # batch element into a (K, 3) matrix so a single batched matmul rotates them all
    # (einsum over (N, H, 3) was 15x slower for N = 1024).
    rows_b = w.reshape(*batch, -1, 3)  # (*B, K, 3), K = 2 * prod(E)
    rows_a = rows_b @ R.swapaxes(-1, -2)
    return rows_a.reshape(w.shape)


def wrench_world_to_base(R_world_base: Array, wrench_world: Array) -> Array:
    """World-frame wrench -> base frame: ``v_base = R_world_base^T v_world`` for f and t.

    ``R_world_base`` ``(*B, 3, 3)`` is the base orientation (columns are the base axes in
    world) and ``wrench_world`` ``(*B, *E, 6)`` the world-frame wrenches, e.g. ``(N, 6)`` or
    ``(N, H, 6)``. Returns ``wrench_base``, ``(*B, *E, 6)``.
    """
    R = _as_rotation(R_world_base, "R_world_base")
    return rotate_wrench(R.swapaxes(-1, -2), wrench_world)


def wrench_base_to_world(R_world_base: Array, wrench_base: Array) -> Array:
    """Base-frame wrench -> world frame: ``v_world = R_world_base v_base`` for f and t.

    ``R_world_base`` ``(*B, 3, 3)`` is the base orientation (columns are the base axes in
    world) and ``wrench_base`` ``(*B, *E, 6)`` the base-frame wrenches. Returns
    ``wrench_world``, ``(*B, *E, 6)``.
    """
    return rotate_wrench(R_world_base, wrench_base)


def wrench_to_com(wrench_world: Array, point_world: Array, com_world: Array) -> Array:
    """Shift a world-frame wrench acting at ``point_world`` to act at ``com_world``.

    ``f_com = f``, ``t_com = t_p + (p - c) x f`` (all world frame). The result is what
    MuJoCo's ``data.xfrc_applied[body]`` expects (world-frame force and torque at the body's
    COM ``data.xipos[body]``) to reproduce a wrench applied at ``p``, e.g. the base's
    geometric centre ``data.xpos[base]`` as in the paper.

    ``wrench_world`` ``(N, 6)`` is ``[f, t_p]`` in the world frame, the torque about
    ``point_world`` (N / Nm); ``point_world`` ``(N, 3)`` is the application point and
    ``com_world`` ``(N, 3)`` the body's centre of mass, both in world (m). Leading dims
    broadcast; a single ``(6,)``, ``(3,)``, ``(3,)`` triple works as well. Returns
    ``wrench_com_world``, ``(N, 6)`` ``[f, t_com]`` in the world frame.
    """
    w = _as_wrench(wrench_world, "wrench_world")
    xp = namespace(w)
    p = point_world if is_tensor(point_world) else np.asarray(point_world, dtype=np.float64)
    c = com_world if is_tensor(com_world) else np.asarray(com_world, dtype=np.float64)
    for name, arr in (("point_world", p), ("com_world", c)):
        if arr.ndim < 1 or arr.shape[-1] != 3:
            raise ValueError(f"{name} must have shape (..., 3); got shape {arr.shape}")
    try:
        shape = np.broadcast_shapes(w.shape[:-1], p.shape[:-1], c.shape[:-1])
    except ValueError as exc:
        raise ValueError(
            "wrench_world (N, 6), point_world (N, 3) and com_world (N, 3) must share their "
            f"leading dims; got {w.shape}, {p.shape}, {c.shape}"
        ) from exc
    force = xp.broadcast_to(w[..., 0:3], (*shape, 3))
    out = empty(w, (*shape, 6))
    out[..., 0:3] = force
    out[..., 3:6] = w[..., 3:6] + cross(p - c, force)
    return out
