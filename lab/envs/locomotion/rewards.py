"""Reward terms (Miki et al. 2022, supplement S7), named like ``RewardWeights`` fields.

Each term returns an (N,) array; the env sums ``weight * term * policy_dt``. Tracking
terms are positive kernels; the others are penalties (negative weights). The paper's
change to Miki's rewards is heavier weights on base orientation, v_z and roll/pitch rates.
Like the observation terms, they take numpy arrays or torch tensors (``lab.arrays``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from lab.arrays import Array, as_float, namespace
from lab.envs.locomotion.observations import TermInputs


@dataclass
class RewardInputs:
    terms: TermInputs
    prev_qd: Array  # (N, 12) joint velocities one policy step ago
    foot_vel_w: Array  # (N, 4, 3) foot velocities (finite difference over dt)
    terminated: Array  # (N,) bool, not counting time-outs
    dt: float
    base_height_target: float = 0.50


# Kernel widths (squared) of the tracking terms. With commands of at most 0.5 m/s, the
# common 0.25 m^2/s^2 paid a robot standing still 70 % of the reward for a 0.3 m/s command
# (and promoted it in the curriculum); 0.05 pays it 16 %.
LIN_SIGMA2 = 0.05
ANG_SIGMA2 = 0.1


def lin_vel_tracking(r: RewardInputs) -> Array:
    err = r.terms.command[:, 0:2] - r.terms.state.lin_vel_b[:, 0:2]
    xp = namespace(err)
    return xp.exp(-xp.sum(err * err, axis=-1) / LIN_SIGMA2)


def ang_vel_tracking(r: RewardInputs) -> Array:
    err = r.terms.command[:, 2] - r.terms.state.ang_vel_b[:, 2]
    return namespace(err).exp(-(err * err) / ANG_SIGMA2)


def lin_vel_z(r: RewardInputs) -> Array:
    return r.terms.state.lin_vel_b[:, 2] ** 2


def ang_vel_xy(r: RewardInputs) -> Array:
    w = r.terms.state.ang_vel_b
    return namespace(w).sum(w[:, 0:2] ** 2, axis=-1)


# A command under this norm (|(v_x, v_y, w_z)|, m/s and rad/s) counts as standing.
STANDING_COMMAND = 0.05


def ang_vel_xy_standing(r: RewardInputs) -> Array:
    """Roll/pitch rate squared while the command is standing (|command| < 0.05), else 0:
    a calm stance for a carried arm that does not restrain the walking gait."""
    w, c = r.terms.state.ang_vel_b, r.terms.command
    xp = namespace(w)
    standing = xp.sum(c * c, axis=-1) < STANDING_COMMAND**2
    return xp.where(standing, xp.sum(w[:, 0:2] ** 2, axis=-1), 0.0 * w[:, 0])


def orientation(r: RewardInputs) -> Array:
    g = r.terms.state.gravity_b
    return namespace(g).sum(g[:, 0:2] ** 2, axis=-1)


def base_height(r: RewardInputs) -> Array:
    s = r.terms.state
    ground = r.terms.terrain.height_at(s.foot_pos_w[:, :, 0:2]).mean(axis=-1)
    return (s.base_pos_w[:, 2] - ground - r.base_height_target) ** 2


def foot_clearance(r: RewardInputs) -> Array:
    """Swing feet lower above the terrain than the trajectory generator asks for."""
    s = r.terms.state
    ground = r.terms.terrain.height_at(s.foot_pos_w[:, :, 0:2])
    clearance = s.foot_pos_w[:, :, 2] - r.terms.foot_radius - ground
    xp = namespace(clearance)
    short = xp.clip(r.terms.swing_height - clearance, 0.0, None)
    return xp.sum(xp.where(r.terms.phase > 0.0, short * short, 0.0), axis=-1) * 100.0


def collision(r: RewardInputs) -> Array:
    s = r.terms.state
    return as_float(s.body_contact.sum(axis=-1), s.q)


def joint_velocity(r: RewardInputs) -> Array:
    qd = r.terms.state.qd
    return namespace(qd).sum(qd**2, axis=-1)


def joint_acceleration(r: RewardInputs) -> Array:
    qdd = (r.terms.state.qd - r.prev_qd) / r.dt
    return namespace(qdd).sum(qdd**2, axis=-1)


def action_rate(r: RewardInputs) -> Array:
    da = r.terms.action - r.terms.prev_action
    return namespace(da).sum(da**2, axis=-1)


def action_smoothness(r: RewardInputs) -> Array:
    t = r.terms
    dda = t.action - 2.0 * t.prev_action + t.prev_prev_action
    return namespace(dda).sum(dda**2, axis=-1)


def torque(r: RewardInputs) -> Array:
    tau = r.terms.state.tau
    return namespace(tau).sum(tau**2, axis=-1)


def slip(r: RewardInputs) -> Array:
    xp = namespace(r.foot_vel_w)
    v = xp.sum(r.foot_vel_w[:, :, 0:2] ** 2, axis=-1)
    return xp.sum(xp.where(r.terms.state.foot_contact, v, 0.0), axis=-1)


def termination(r: RewardInputs) -> Array:
    return as_float(r.terminated, r.terms.state.q)


TERMS: dict[str, Callable[[RewardInputs], Array]] = {
    f.__name__: f
    for f in (
        lin_vel_tracking,
        ang_vel_tracking,
        lin_vel_z,
        ang_vel_xy,
        ang_vel_xy_standing,
        orientation,
        base_height,
        foot_clearance,
        collision,
        joint_velocity,
        joint_acceleration,
        action_rate,
        action_smoothness,
        torque,
        slip,
        termination,
    )
}
