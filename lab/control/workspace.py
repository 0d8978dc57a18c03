"""Where the end-effector can go around ALMA's base: the cheap safety clamp that the MPC
applies to targets and that IK starts from."""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from lab.robot.arm import require_arm
from lab.robot.description import Body, RobotDescription


def _body_of_joint(desc: RobotDescription, joint: str) -> Body:
    for b in desc.bodies:
        if b.joint is not None and b.joint.name == joint:
            return b
    raise KeyError(f"no body moves with joint {joint!r}")


def _trunk_box(desc: RobotDescription) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds (base frame) of the root body's collision boxes."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for g in desc.root.geoms:
        if g.kind == "box" and g.collision:
            half = np.abs(g.pose.R) @ np.asarray(g.size, dtype=float)
            lo = np.minimum(lo, g.pose.p - half)
            hi = np.maximum(hi, g.pose.p + half)
    if not np.all(np.isfinite(lo)):
        return np.zeros(3), np.zeros(3)
    return lo, hi


@dataclass(frozen=True)
class Workspace:
    """Where the end-effector can go, in the base frame: a spherical shell around the
    shoulder pivot (the SH_FLE joint, on the SH_ROT axis) with radii ``[r_min, r_max]``,
    minus the trunk box ``[box_lo, box_hi]`` (the base's collision boxes plus a margin).
    A cheap safety clamp for the MPC; ``lab.control.ik`` finds the exact reachable point."""

    shoulder_b: np.ndarray  # (3,)
    r_min: float
    r_max: float
    box_lo: np.ndarray  # (3,)
    box_hi: np.ndarray  # (3,)

    @staticmethod
    def of(
        desc: RobotDescription, fk: ca.Function, margin: float = 0.03, box_margin: float = 0.03
    ) -> Workspace:
        """From the description (joint origins) and the arm FK ``fk(q) -> (p_b, R_b)``;
        ``margin`` shrinks the shell (m), ``box_margin`` grows the trunk box (m)."""
        arm = require_arm(desc, "and no workspace")
        rot = _body_of_joint(desc, arm.joints[0]).pose  # SH_ROT body in the base
        fle = _body_of_joint(desc, arm.joints[1]).pose  # SH_FLE body in SH_ROT's
        shoulder_b = rot.p + rot.R @ fle.p
        dist = []
        for el in np.linspace(-math.pi, math.pi, 73):  # elbow sweep, other joints at zero
            q = np.zeros(len(arm.joints))
            q[2] = el
            dist.append(np.linalg.norm(np.asarray(fk(q)[0]).ravel() - shoulder_b))
        lo, hi = _trunk_box(desc)
        return Workspace(
            shoulder_b=shoulder_b,
            r_min=float(min(dist)) + margin,
            r_max=float(max(dist)) - margin,
            box_lo=lo - box_margin,
            box_hi=hi + box_margin,
        )

    def clamp_base(self, p_b: np.ndarray, extra_reach: float = 0.0) -> np.ndarray:
        """Base-frame points (M, 3) clamped into the shell (outer radius ``r_max +
        extra_reach``: what a moving base adds) and lifted out of the trunk box."""
        d = p_b - self.shoulder_b
        r = np.sqrt(np.einsum("ij,ij->i", d, d))
        scale = np.clip(r, self.r_min, self.r_max + extra_reach) / np.maximum(r, 1e-9)
        out = self.shoulder_b + d * scale[:, None]
        tiny = r < 1e-9
        if tiny.any():  # at the pivot: straight up
            out[tiny] = self.shoulder_b + np.array([0.0, 0.0, self.r_min])
        inside = np.all((out > self.box_lo) & (out < self.box_hi), axis=1)
        if np.any(inside):
            out[inside, 2] = self.box_hi[2]
        return out

    def clamp_point(self, x: float, y: float, z: float, extra_reach: float = 0.0) -> tuple:
        """``clamp_base`` of one base-frame point, in plain floats (a few microseconds
        where the array version costs tens: the MPC clamps one point every tick)."""
        sx, sy, sz = (float(v) for v in self.shoulder_b)
        dx, dy, dz = x - sx, y - sy, z - sz
        r = math.sqrt(dx * dx + dy * dy + dz * dz)
        if r < 1e-9:  # at the pivot: straight up
            out = [sx, sy, sz + self.r_min]
        else:
            scale = min(max(r, self.r_min), self.r_max + extra_reach) / r
            out = [sx + dx * scale, sy + dy * scale, sz + dz * scale]
        lo, hi = self.box_lo, self.box_hi
        if all(lo[i] < out[i] < hi[i] for i in range(3)):
            out[2] = float(hi[2])
        return out[0], out[1], out[2]
