"""Station keeping: where a walking base is held while the arm alone reaches the target.

The anchor ``a = (x, y, yaw)`` (world) is

- **set** where the base stands once the target is within the arm's reach from there and
  the base command has settled (``|c_xy|, |c_wz| < MpcConfig.settle_command``);
- **kept** while the target stays within the arm's reach from the anchor and the last plan
  reaches it (its end stops at most ``MpcConfig.anchor_short_m`` short: a stretched arm
  held back by its torque bound lets the base walk closer instead);
- **dropped** otherwise, and whenever the base may not walk: then the plan walks the base
  as it would without an anchor.

While held, the MPC's cost draws the planned base to it (``ocp``: ``w_a |p_xy - a_xy|^2 +
w_ay (r_z - a_yaw)^2``), so a locomotion policy that creeps at a zero command is brought
back instead of wandering off while the arm makes up for it. "Within reach" is the
workspace clamp (``lab.control.workspace``) leaving the point where it is, within 1 mm.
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


class StationKeeping:
    """The anchor's state (module docstring); ``update`` once per MPC tick."""

    def __init__(self, workspace: Workspace, settle_command: float, short_m: float) -> None:
        self.workspace = workspace
        self.settle_command, self.short_m = float(settle_command), float(short_m)
        self.anchor: np.ndarray | None = None  # (3,) [x, y, yaw], or None

    def reset(self) -> None:
        self.anchor = None

    def update(
        self,
        base_pose: np.ndarray,
        target_w: np.ndarray | None,
        command: np.ndarray,
        short_m: float,
        may_walk: bool,
    ) -> np.ndarray | None:
        """The anchor for this tick, its yaw unwrapped next to the base's: ``base_pose``
        (6,) measured; ``target_w`` the target at t0, None when the workspace clamp moved
        it (too near the shoulder, inside the trunk); ``command`` (3,) the base command at
        t0; ``short_m`` how far the last plan's end stopped short of its target."""
        if not may_walk or target_w is None:
            self.anchor = None
            return None
        b = np.asarray(base_pose, dtype=float)
        if self.anchor is not None:
            held = np.array([*self.anchor[0:2], b[2], b[3], b[4], self.anchor[2]])
            if not within_reach(self.workspace, held, target_w) or short_m > self.short_m:
                self.anchor = None
        settled = bool(np.all(np.abs(command) < self.settle_command))
        if self.anchor is None and settled and within_reach(self.workspace, b, target_w):
            self.anchor = np.array([b[0], b[1], b[5]])
        if self.anchor is None:
            return None
        self.anchor[2] = b[5] + math.remainder(self.anchor[2] - b[5], 2.0 * math.pi)
        return self.anchor
