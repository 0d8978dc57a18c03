"""Station keeping: where a walking base is held while the arm alone reaches the target.

The anchor ``a = (x, y, yaw)`` (world) is

- **set** where the base stands once the target is within the arm's reach from there and
  the base command has settled (``|c_xy|, |c_wz| < MpcConfig.settle_command``);
- **kept** while the target stays within the arm's reach from the anchor and the plans
  reach it: a plan whose end stops more than ``MpcConfig.anchor_short_m`` short, on every
  tick for ``SHORT_GRACE_S``, is a stretched arm held back by its torque bound;
- **dropped** otherwise, and whenever the base may not walk: then the plan walks the base
  as it would without an anchor. A plan that has stopped short that long also keeps a
  new anchor from being set until a plan reaches the target again, so the base walks
  closer instead of being held where the arm cannot hold the target (at a zero command
  the anchor would otherwise be set again on the next tick).

While held, the MPC's cost draws the planned base to it (``ocp``: ``w_a |p_xy - a_xy|^2 +
w_ay (r_z - a_yaw)^2``), so a locomotion policy that creeps at a zero command is brought
back instead of wandering off while the arm makes up for it. "Within reach" is the
workspace clamp (``lab.control.workspace``) leaving the point where it is, within 1 mm.

While no anchor is held, a base that walks heads for a **standoff** ``g`` (``standoff``),
drawn by the same cost with its own weight: the point from which the target lies at
distance ``D`` along the line from the base to the target, ``g = p_xy - D u``,
``u = (p_xy - b_xy) / |p_xy - b_xy|``, the base keeping its heading. ``D`` (0.3-1.0 m, in
1 cm steps) puts the target, seen from ``g``, closest to the middle of the arm's shell,
``|p_b - s| = (r_min + r_max) / 2``, among the points at least ``STANDOFF_MARGIN_M``
inside the shell and outside the trunk box. A far target draws the base until the arm
reaches it with room in every direction; a target over the trunk or at the shoulder sends
it back. Without it the base walks only until the target enters the shell's edge, the
command's slow decay (its rate costs) carries it on past the target, and the arm ends
stretched, or over the trunk.
"""

from __future__ import annotations

import math

import numpy as np

from lab.control.workspace import Workspace
from lab.robot.spatial import rpy_to_matrix


def within_reach(workspace: Workspace, base_pose: np.ndarray, point_w: np.ndarray) -> bool:
    """Whether the arm alone reaches ``point_w`` (world) from ``base_pose`` (6,)."""
    b = np.asarray(base_pose, dtype=float)
    R = rpy_to_matrix(b[3:6])
    p_b = R.T @ (np.asarray(point_w, dtype=float) - b[0:3])
    c = workspace.clamp_point(float(p_b[0]), float(p_b[1]), float(p_b[2]), 0.0)
    return math.dist(c, p_b) < 1e-3


SHORT_GRACE_S = 0.5  # s: how long plans may stop short before the anchor gives way
STANDOFF_MARGIN_M = 0.05  # m: how far inside the shell and outside the trunk box
STANDOFF_RANGE_M = (0.3, 1.0)  # m: the distances D tried, in 1 cm steps


def comfortable(workspace: Workspace, p_b: np.ndarray) -> float | None:
    """|p_b - s| (the distance from the shoulder) of a base-frame point at least
    ``STANDOFF_MARGIN_M`` inside the shell and outside the trunk box; None otherwise."""
    r = _comfortable_r(workspace, np.asarray(p_b, dtype=float)[None])[0]
    return None if math.isnan(r) else float(r)


def _comfortable_r(workspace: Workspace, p_b: np.ndarray) -> np.ndarray:
    """``comfortable`` for each row of ``p_b`` (N, 3): the distances (N,), NaN where not."""
    m = STANDOFF_MARGIN_M
    r = np.sqrt(np.sum((p_b - workspace.shoulder_b) ** 2, axis=1))
    in_shell = (workspace.r_min + m <= r) & (r <= workspace.r_max - m)
    in_box = np.all((p_b > workspace.box_lo - m) & (p_b < workspace.box_hi + m), axis=1)
    return np.where(in_shell & ~in_box, r, np.nan)


def standoff(workspace: Workspace, base_pose: np.ndarray, point_w: np.ndarray) -> np.ndarray | None:
    """The standoff ``[x, y, yaw]`` of a walking base for the target ``point_w`` (module
    docstring); None when no distance in ``STANDOFF_RANGE_M`` puts it comfortably in reach.
    Every distance ``D`` is tried at once; the first of equally good ones wins."""
    b = np.asarray(base_pose, dtype=float)
    p = np.asarray(point_w, dtype=float)
    d = p[0:2] - b[0:2]
    dist = math.hypot(d[0], d[1])
    u = d / dist if dist > 1e-3 else np.array([math.cos(b[5]), math.sin(b[5])])
    R = rpy_to_matrix(b[3:6])
    D = np.arange(STANDOFF_RANGE_M[0], STANDOFF_RANGE_M[1] + 1e-9, 0.01)
    g = p[0:2] - D[:, None] * u  # (N, 2)
    rel = np.column_stack([p[0] - g[:, 0], p[1] - g[:, 1], np.full(len(D), p[2] - b[2])])
    p_b = rel @ R  # each row R^T (p - [g, b_z])
    r = _comfortable_r(workspace, p_b)
    ok = np.flatnonzero(~np.isnan(r))
    if ok.size == 0:
        return None
    gap = np.abs(r[ok] - 0.5 * (workspace.r_min + workspace.r_max))
    best = g[ok[int(np.argmin(gap))]]
    return np.array([best[0], best[1], b[5]])


class StationKeeping:
    """The anchor's state (module docstring); ``update`` once per MPC tick."""

    def __init__(self, workspace: Workspace, settle_command: float, short_m: float) -> None:
        self.workspace = workspace
        self.settle_command, self.short_m = float(settle_command), float(short_m)
        self.anchor: np.ndarray | None = None  # (3,) [x, y, yaw], or None
        self._short_since: float | None = None  # since when every plan stopped short

    def reset(self) -> None:
        self.anchor = None
        self._short_since = None

    def update(
        self,
        base_pose: np.ndarray,
        target_w: np.ndarray | None,
        command: np.ndarray,
        short_m: float,
        may_walk: bool,
        t: float,
    ) -> np.ndarray | None:
        """The anchor for this tick, its yaw unwrapped next to the base's: ``base_pose``
        (6,) measured; ``target_w`` the target at t0, None when the workspace clamp moved
        it (too near the shoulder, inside the trunk); ``command`` (3,) the base command at
        t0; ``short_m`` how far the last plan's end stopped short of its target; ``t`` the
        time (s)."""
        if not short_m > self.short_m:
            self._short_since = None
        elif self._short_since is None or t < self._short_since:
            self._short_since = t
        stuck = self._short_since is not None and t - self._short_since >= SHORT_GRACE_S
        if not may_walk or target_w is None:
            self.anchor = None
            return None
        b = np.asarray(base_pose, dtype=float)
        if self.anchor is not None:
            held = np.array([*self.anchor[0:2], b[2], b[3], b[4], self.anchor[2]])
            if stuck or not within_reach(self.workspace, held, target_w):
                self.anchor = None
        settled = bool(np.all(np.abs(command) < self.settle_command))
        if (
            self.anchor is None
            and settled
            and not stuck
            and within_reach(self.workspace, b, target_w)
        ):
            self.anchor = np.array([b[0], b[1], b[5]])
        if self.anchor is None:
            return None
        self.anchor[2] = b[5] + math.remainder(self.anchor[2] - b[5], 2.0 * math.pi)
        return self.anchor
