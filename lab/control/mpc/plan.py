"""The layout of an MPC plan: the stacked vector ``w = [x_0, u_0, x_1, ..., u_{K-1}, x_K]``
(``nx`` states and ``nu`` inputs per node, ``config``'s state layout), and the plans the
tick builds from others (a resting one, one shifted in time)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lab.control.mpc.config import I_C, I_V, NB, NB_U, NXB


@dataclass(frozen=True)
class PlanLayout:
    """``K`` intervals of ``dt``, ``n`` arm joints (limits ``q_lower``, ``q_upper``)."""

    K: int
    n: int
    nx: int
    nu: int
    dt: float
    q_lower: np.ndarray
    q_upper: np.ndarray

    @property
    def size(self) -> int:
        return (self.K + 1) * self.nx + self.K * self.nu

    def split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``w`` -> states X (K+1, nx) and inputs U (K, nu)."""
        Z = np.concatenate([w, np.zeros(self.nu)]).reshape(self.K + 1, self.nx + self.nu)
        return Z[:, : self.nx], Z[: self.K, self.nx :]

    def join(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """States X (K+1, nx) and inputs U (K, nu) -> ``w``."""
        Z = np.concatenate([X, np.vstack([U, np.zeros((1, self.nu))])], axis=1)
        return Z.ravel()[: self.size].copy()

    def resting(self, base_pose: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The plan that stays at ``base_pose`` (6,) and ``q`` (n,), at rest."""
        X = np.tile(
            np.concatenate([base_pose, np.zeros(NXB - NB), q, np.zeros(self.n)]), (self.K + 1, 1)
        )
        return self.join(X, np.zeros((self.K, self.nu)))

    def shifted(self, w: np.ndarray, shift_s: float) -> np.ndarray:
        """The plan ``w`` re-sampled ``shift_s`` later on the same grid: joint states on the
        exact piecewise-quadratic trajectory, base states linearly, inputs held; past the
        horizon the plan stays at its final state, at rest; joints clipped into their
        limits."""
        K, n, dt = self.K, self.n, self.dt
        X, U = self.split(w)
        ts = np.arange(K + 1) * dt + max(0.0, float(shift_s))
        j = np.minimum((ts / dt).astype(int), K - 1)
        s = (ts - j * dt)[:, None]
        a = U[j, NB_U : NB_U + n]
        Xn = X[j] + (s / dt) * (X[j + 1] - X[j])
        Xn[:, NXB : NXB + n] = X[j, NXB : NXB + n] + s * X[j, NXB + n :] + 0.5 * s * s * a
        Xn[:, NXB + n :] = X[j, NXB + n :] + s * a
        Un = U[j[:K]].copy()
        past = ts > K * dt + 1e-9  # (at exactly K dt the last node is still the plan)
        if np.any(past):
            Xn[past] = X[K]
            Xn[past, NXB + n :] = 0.0
            Un[past[:K]] = 0.0
        Xn[:, NXB : NXB + n] = np.clip(Xn[:, NXB : NXB + n], self.q_lower, self.q_upper)
        return self.join(Xn, Un)

    def motion_at(self, w: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
        """The base velocity and command (3,) the plan ``w`` predicts ``s`` after its start
        (clamped to the horizon): the velocity interpolated linearly, the command moved
        on by its rate."""
        X, U = self.split(w)
        s = min(max(s, 0.0), self.K * self.dt)
        k = min(int(s / self.dt), self.K - 1)
        f = s / self.dt - k
        v = X[k, I_V:I_C] + f * (X[k + 1, I_V:I_C] - X[k, I_V:I_C])
        return v, X[k, I_C:NXB] + (s - k * self.dt) * U[k, 0:NB_U]

    def parked(self, w: np.ndarray) -> np.ndarray:
        """The plan ``w`` with the base at rest: no velocity, no command, no rates."""
        X, U = self.split(w)
        U[:, 0:NB_U] = 0.0
        X[:, I_V:NXB] = 0.0
        return self.join(X, U)


def finite3(v: object) -> np.ndarray | None:
    """``v`` as 3 finite floats, or None."""
    try:
        a = np.asarray(v, dtype=float).reshape(3)
    except (ValueError, TypeError):
        return None
    return a if np.all(np.isfinite(a)) else None


def clamp_command(
    c: np.ndarray, v_max: float, w_z_max: float, v_turning: float | None = None
) -> np.ndarray:
    """A copy of the base command ``(c_x, c_y, c_wz)`` with ``|c_wz| <= w_z_max`` (clipped)
    and ``|c_xy|`` (scaled) within the speed allowed at that yaw rate,
    ``sqrt(v_max^2 - (v_max^2 - v_turning^2) (c_wz / w_z_max)^2)`` (``v_turning`` the speed
    at full yaw rate; None: ``v_max`` at every yaw rate)."""
    out = np.array(c, dtype=float)
    out[2] = min(max(out[2], -w_z_max), w_z_max)
    vt = v_max if v_turning is None else v_turning
    allowed = math.sqrt(max(v_max**2 - (v_max**2 - vt**2) * (out[2] / w_z_max) ** 2, 0.0))
    speed = math.hypot(out[0], out[1])
    if speed > allowed:
        out[0:2] *= allowed / speed
    return out


def clamp_joint_state(
    q: np.ndarray,
    qd: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    omega_max: float,
    alpha_max: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The joint state inside the MPC's constraint set: positions into ``[lower, upper]``,
    velocities to ``|omega| <= omega_max`` and to those from which full braking
    (``alpha_max``) stops before a limit, ``omega^2 <= 2 alpha_max d``."""
    q_c = np.clip(q, lower, upper)
    up = np.minimum(omega_max, np.sqrt(2.0 * alpha_max * (upper - q_c)))
    dn = np.minimum(omega_max, np.sqrt(2.0 * alpha_max * (q_c - lower)))
    return q_c, np.clip(qd, -dn, up)


def tick_time(t: float | None, t_prev: float | None, dt: float) -> float:
    """A tick's time: ``t`` when it is a finite number, else one node (``dt``) after the
    previous tick ``t_prev`` (0 without one)."""
    try:
        if t is not None and math.isfinite(float(t)):
            return float(t)
    except (TypeError, ValueError):
        pass
    return (t_prev + dt) if t_prev is not None else 0.0
