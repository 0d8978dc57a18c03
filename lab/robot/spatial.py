"""Small rigid-body helpers used by the robot description (numpy only).

Conventions: rotation matrices map child coordinates to parent coordinates
(``v_parent = R @ v_child + p``); quaternions are ``(w, x, y, z)`` (MuJoCo's order; the
Pinocchio order ``(x, y, z, w)`` is handled only in ``lab.robot.conventions``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from lab.arrays import Array, namespace


def cross(a: Array, b: Array) -> Array:
    """``a x b`` over the last axis of (..., 3) arrays (broadcast), the same numbers as
    ``np.cross`` at a fraction of its per-call cost, which dominates for the control
    loop's single 3-vectors. Torch tensors in, a tensor out (``lab.arrays``)."""
    xp = namespace(a, b)
    if xp is np:
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        if a.ndim == 1 and b.ndim == 1:
            (a0, a1, a2), (b0, b1, b2) = a.tolist(), b.tolist()
            return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return xp.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def rpy_to_matrix(rpy: np.ndarray | tuple[float, float, float]) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, then y, then z): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> unit quaternion (w, x, y, z) with w >= 0."""
    m = np.asarray(R, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array(
            [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        )
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array(
            [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
        )
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array(
            [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
        )
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array(
            [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
        )
    q /= np.linalg.norm(q)
    return q if q[0] >= 0.0 else -q


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> rotation matrix (3, 3); ``q`` is normalised first,
    ``q / sqrt(q . q)``: the same numbers as ``q / np.linalg.norm(q)``, without its
    overhead on a 4-vector."""
    q = np.asarray(q, dtype=float)
    n = math.sqrt(q.dot(q))
    w, x, y, z = (v / n for v in q.tolist())
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass(frozen=True)
class Pose:
    """A rigid transform: ``x_parent = R @ x_child + p``."""

    p: np.ndarray  # (3,)
    R: np.ndarray  # (3, 3)

    @staticmethod
    def identity() -> Pose:
        return Pose(np.zeros(3), np.eye(3))

    @staticmethod
    def from_xyz_rpy(xyz, rpy) -> Pose:
        return Pose(np.asarray(xyz, dtype=float), rpy_to_matrix(rpy))

    def __matmul__(self, other: Pose) -> Pose:
        return Pose(self.R @ other.p + self.p, self.R @ other.R)

    def inverse(self) -> Pose:
        return Pose(-self.R.T @ self.p, self.R.T)

    @property
    def quat(self) -> np.ndarray:
        return matrix_to_quat(self.R)


@dataclass(frozen=True)
class Inertial:
    """Mass, centre of mass ``com`` (3,) and inertia ``I`` (3, 3) about the COM, both in the
    owning body's frame."""

    mass: float
    com: np.ndarray
    I: np.ndarray

    @staticmethod
    def zero() -> Inertial:
        return Inertial(0.0, np.zeros(3), np.zeros((3, 3)))

    def transformed(self, pose: Pose) -> Inertial:
        """The same inertia expressed in a parent frame, given the child-in-parent pose."""
        return Inertial(self.mass, pose.R @ self.com + pose.p, pose.R @ self.I @ pose.R.T)

    def __add__(self, other: Inertial) -> Inertial:
        """Combine two inertias given in the same frame (parallel-axis theorem)."""
        m = self.mass + other.mass
        if m <= 0.0:
            return Inertial.zero()
        com = (self.mass * self.com + other.mass * other.com) / m

        def shifted(part: Inertial) -> np.ndarray:
            d = part.com - com
            return part.I + part.mass * (float(d @ d) * np.eye(3) - np.outer(d, d))

        return Inertial(m, com, shifted(self) + shifted(other))


def box_inertia(mass: float, size: tuple[float, float, float]) -> np.ndarray:
    """Inertia (3, 3) of a solid box with full side lengths ``size`` about its centre."""
    a, b, c = size
    return mass / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])


def cylinder_inertia_z(mass: float, radius: float, length: float) -> np.ndarray:
    """Inertia (3, 3) of a solid cylinder along z about its centre."""
    ixx = mass * (3 * radius * radius + length * length) / 12.0
    return np.diag([ixx, ixx, 0.5 * mass * radius * radius])


def sphere_inertia(mass: float, radius: float) -> np.ndarray:
    return np.eye(3) * 0.4 * mass * radius * radius


def rpy_from_matrix(R: ArrayLike) -> np.ndarray:
    """(roll, pitch, yaw) with ``R = Rz(yaw) Ry(pitch) Rx(roll)``, pitch in [-pi/2, pi/2]."""
    M = np.asarray(R, dtype=float)
    pitch = math.asin(max(-1.0, min(1.0, -float(M[2, 0]))))
    roll = math.atan2(float(M[2, 1]), float(M[2, 2]))
    yaw = math.atan2(float(M[1, 0]), float(M[0, 0]))
    return np.array([roll, pitch, yaw])


def base_pose_from(p_world: ArrayLike, R_world_base: ArrayLike) -> np.ndarray:
    """MPC base pose (6,) = [p_x, p_y, p_z, roll, pitch, yaw] from position and rotation."""
    p = np.asarray(p_world, dtype=float).reshape(3)
    return np.concatenate([p, rpy_from_matrix(R_world_base)])
