"""Reward terms (Miki et al. 2022, supplement S7), named like ``RewardWeights`` fields.

Each term returns an (N,) array; the env sums ``weight * term * policy_dt``. Tracking
terms are positive kernels; the others are penalties (negative weights). The paper's
change to Miki's rewards is heavier weights on base orientation, v_z and roll/pitch rates.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from lab.envs.locomotion.observations import TermInputs


@dataclass
class RewardInputs:
    terms: TermInputs
    prev_qd: np.ndarray  # (N, 12) joint velocities one policy step ago
    foot_vel_w: np.ndarray  # (N, 4, 3) foot velocities (finite difference over dt)
    terminated: np.ndarray  # (N,) bool, not counting time-outs
    dt: float
    base_height_target: float = 0.50


# Kernel widths (squared) of the tracking terms. With commands of at most 0.5 m/s, the
# common 0.25 m^2/s^2 paid a robot standing still 70 % of the reward for a 0.3 m/s command
# (and promoted it in the curriculum); 0.05 pays it 16 %.
LIN_SIGMA2 = 0.05
ANG_SIGMA2 = 0.1


def lin_vel_tracking(r: RewardInputs) -> np.ndarray:
    err = r.terms.command[:, 0:2] - r.terms.state.lin_vel_b[:, 0:2]
    return np.exp(-np.sum(err * err, axis=-1) / LIN_SIGMA2)


def ang_vel_tracking(r: RewardInputs) -> np.ndarray:
    err = r.terms.command[:, 2] - r.terms.state.ang_vel_b[:, 2]
    return np.exp(-(err * err) / ANG_SIGMA2)


def lin_vel_z(r: RewardInputs) -> np.ndarray:
    return r.terms.state.lin_vel_b[:, 2] ** 2


def ang_vel_xy(r: RewardInputs) -> np.ndarray:
    return np.sum(r.terms.state.ang_vel_b[:, 0:2] ** 2, axis=-1)


def orientation(r: RewardInputs) -> np.ndarray:
    return np.sum(r.terms.state.gravity_b[:, 0:2] ** 2, axis=-1)


def base_height(r: RewardInputs) -> np.ndarray:
    s = r.terms.state
    ground = r.terms.terrain.height_at(s.foot_pos_w[:, :, 0:2]).mean(axis=-1)
    return (s.base_pos_w[:, 2] - ground - r.base_height_target) ** 2


def foot_clearance(r: RewardInputs) -> np.ndarray:
    """Swing feet lower above the terrain than the trajectory generator asks for."""
    s = r.terms.state
    ground = r.terms.terrain.height_at(s.foot_pos_w[:, :, 0:2])
    clearance = s.foot_pos_w[:, :, 2] - r.terms.foot_radius - ground
    short = np.maximum(r.terms.swing_height - clearance, 0.0)
    return np.sum(np.where(r.terms.phase > 0.0, short * short, 0.0), axis=-1) * 100.0


def collision(r: RewardInputs) -> np.ndarray:
    return r.terms.state.body_contact.sum(axis=-1).astype(np.float64)


def joint_velocity(r: RewardInputs) -> np.ndarray:
    return np.sum(r.terms.state.qd**2, axis=-1)


def joint_acceleration(r: RewardInputs) -> np.ndarray:
    return np.sum(((r.terms.state.qd - r.prev_qd) / r.dt) ** 2, axis=-1)


def action_rate(r: RewardInputs) -> np.ndarray:
    return np.sum((r.terms.action - r.terms.prev_action) ** 2, axis=-1)


def action_smoothness(r: RewardInputs) -> np.ndarray:
    t = r.terms
    return np.sum((t.action - 2.0 * t.prev_action + t.prev_prev_action) ** 2, axis=-1)


def torque(r: RewardInputs) -> np.ndarray:
    return np.sum(r.terms.state.tau**2, axis=-1)


def slip(r: RewardInputs) -> np.ndarray:
    v = np.sum(r.foot_vel_w[:, :, 0:2] ** 2, axis=-1)
    return np.sum(np.where(r.terms.state.foot_contact, v, 0.0), axis=-1)


def termination(r: RewardInputs) -> np.ndarray:
    return r.terminated.astype(np.float64)


TERMS: dict[str, Callable[[RewardInputs], np.ndarray]] = {
    f.__name__: f
    for f in (
        lin_vel_tracking,
        ang_vel_tracking,
        lin_vel_z,
        ang_vel_xy,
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
