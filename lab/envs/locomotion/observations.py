"""Observation terms: small pure functions of ``TermInputs``, named like their config keys.

Groups (``ObservationConfig.groups``) concatenate terms. ``proprio`` follows Lee 2020 /
Miki 2022 (base twist, gravity, joints, previous action, leg phases, command);
``height_scan`` samples the terrain on circles around each foot; ``wrench`` is paper eq. 6,
``o_w = [w_0, w_0.2, ..., w_0.8 (base frame), command, v_base, w_base]``; ``privileged``
holds what only the simulator knows (teacher). The ``*_noisy`` groups are the student's.

Scales bring every term to O(1): forces / 100 N, torques / 50 Nm, as in ``SCALES``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from lab.envs.locomotion.gait import NOMINAL_Q
from lab.envs.locomotion.state import LocoState

FORCE_SCALE = 100.0  # N
TORQUE_SCALE = 50.0  # Nm
WRENCH_SCALE = np.array([FORCE_SCALE] * 3 + [TORQUE_SCALE] * 3)


class HeightLookup(Protocol):
    """Terrain height interface: ``lab.terrain.HeightField`` or ``FlatGround``."""

    def height_at(self, xy: np.ndarray) -> np.ndarray: ...

    def normal_at(self, xy: np.ndarray) -> np.ndarray: ...


class FlatGround:
    def __init__(self, z: float = 0.0):
        self.z = z

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        return np.full(xy.shape[:-1], self.z)

    def normal_at(self, xy: np.ndarray) -> np.ndarray:
        out = np.zeros((*xy.shape[:-1], 3))
        out[..., 2] = 1.0
        return out


@dataclass
class TermInputs:
    """What the terms read besides the robot state (all (N, ...) numpy)."""

    state: LocoState
    command: np.ndarray  # (N, 3) v_x, v_y (base frame), w_z
    action: np.ndarray  # (N, 16) last action
    prev_action: np.ndarray  # (N, 16)
    prev_prev_action: np.ndarray  # (N, 16)
    phase: np.ndarray  # (N, 4) leg phases in [-pi, pi)
    frequency: np.ndarray  # (N, 4) leg frequencies (Hz)
    swing_height: np.ndarray  # (N, 4) trajectory-generator foot lift (m)
    wrench_pred_b: np.ndarray  # (N, 5, 6) predicted wrench on the base, base frame
    wrench_pred_noisy_b: np.ndarray  # (N, 5, 6) the student's noisy copy
    external_wrench_b: np.ndarray  # (N, 6) total wrench applied now (observed + unobserved)
    unobserved_coeffs: np.ndarray  # (N, 6) v_force (kg), v_torque (kg m^2)
    friction: np.ndarray  # (N,)
    payload: np.ndarray  # (N, 4) extra mass (kg), COM offset (m)
    motor_strength: np.ndarray  # (N,)
    terrain: HeightLookup
    scan_offsets: np.ndarray  # (P, 2) scan points around a foot, yaw-aligned frame
    rng: np.random.Generator
    noise: dict[str, float] = field(default_factory=dict)  # term -> uniform noise amplitude
    foot_radius: float = 0.03


def _noisy(x: np.ndarray, inp: TermInputs, key: str) -> np.ndarray:
    amp = inp.noise.get(key, 0.0)
    if amp <= 0.0:
        return x
    return x + inp.rng.uniform(-amp, amp, size=x.shape)


def command(inp: TermInputs) -> np.ndarray:
    return inp.command * np.array([2.0, 2.0, 2.0])


def gravity_base(inp: TermInputs) -> np.ndarray:
    return _noisy(inp.state.gravity_b, inp, "gravity")


def base_lin_vel(inp: TermInputs) -> np.ndarray:
    return _noisy(inp.state.lin_vel_b, inp, "lin_vel") * 2.0


def base_ang_vel(inp: TermInputs) -> np.ndarray:
    return _noisy(inp.state.ang_vel_b, inp, "ang_vel") * 0.25


def joint_pos(inp: TermInputs) -> np.ndarray:
    return _noisy(inp.state.q - NOMINAL_Q, inp, "joint_pos")


def joint_vel(inp: TermInputs) -> np.ndarray:
    return _noisy(inp.state.qd, inp, "joint_vel") * 0.05


def prev_action(inp: TermInputs) -> np.ndarray:
    return inp.action


def leg_phase(inp: TermInputs) -> np.ndarray:
    return np.concatenate([np.sin(inp.phase), np.cos(inp.phase)], axis=-1)


def leg_frequency(inp: TermInputs) -> np.ndarray:
    return inp.frequency - 1.3


def scan_points_w(inp: TermInputs) -> np.ndarray:
    """(N, 4, P, 2) world xy of the scan points around each foot (yaw-aligned circles)."""
    yaw = inp.state.yaw
    c, s = np.cos(yaw), np.sin(yaw)
    off = inp.scan_offsets
    ox = c[:, None] * off[None, :, 0] - s[:, None] * off[None, :, 1]
    oy = s[:, None] * off[None, :, 0] + c[:, None] * off[None, :, 1]
    feet = inp.state.foot_pos_w[:, :, None, 0:2]
    return feet + np.stack([ox, oy], axis=-1)[:, None]


def _foot_scan(inp: TermInputs) -> np.ndarray:
    pts = scan_points_w(inp)
    h = inp.terrain.height_at(pts)
    sole = inp.state.foot_pos_w[:, :, 2:3] - inp.foot_radius
    return np.clip(sole - h, -1.0, 1.0).reshape(inp.state.num, -1)


def foot_scan(inp: TermInputs) -> np.ndarray:
    return _foot_scan(inp)


def foot_scan_noisy(inp: TermInputs) -> np.ndarray:
    return _noisy(_foot_scan(inp), inp, "scan")


def wrench_prediction(inp: TermInputs) -> np.ndarray:
    """(N, 30): w_0 ... w_0.8 in the base frame (paper eq. 6), scaled."""
    return (inp.wrench_pred_b / WRENCH_SCALE).reshape(inp.state.num, -1)


def wrench_prediction_noisy(inp: TermInputs) -> np.ndarray:
    return (inp.wrench_pred_noisy_b / WRENCH_SCALE).reshape(inp.state.num, -1)


def friction(inp: TermInputs) -> np.ndarray:
    return inp.friction[:, None]


def foot_contact(inp: TermInputs) -> np.ndarray:
    return inp.state.foot_contact.astype(np.float64)


def foot_force(inp: TermInputs) -> np.ndarray:
    f_b = np.einsum("nji,nkj->nki", inp.state.R_wb, inp.state.foot_force_w)
    return np.clip(f_b / 300.0, -3.0, 3.0).reshape(inp.state.num, -1)


def external_wrench(inp: TermInputs) -> np.ndarray:
    return inp.external_wrench_b / WRENCH_SCALE


def unobserved_coeffs(inp: TermInputs) -> np.ndarray:
    return inp.unobserved_coeffs / np.array([10.0] * 3 + [2.0] * 3)


def unobserved_coeffs_norm(inp: TermInputs) -> np.ndarray:
    """|v_force| and |v_torque| (paper eq. 10, L_w2 target)."""
    c = inp.unobserved_coeffs
    return np.stack(
        [np.linalg.norm(c[:, 0:3], axis=-1) / 10.0, np.linalg.norm(c[:, 3:6], axis=-1) / 2.0],
        axis=-1,
    )


def terrain_normal(inp: TermInputs) -> np.ndarray:
    n_w = inp.terrain.normal_at(inp.state.foot_pos_w[:, :, 0:2])
    n_b = np.einsum("nji,nkj->nki", inp.state.R_wb, n_w)
    return n_b.reshape(inp.state.num, -1)


def payload(inp: TermInputs) -> np.ndarray:
    return inp.payload * np.array([0.2, 10.0, 10.0, 10.0])


def motor_strength(inp: TermInputs) -> np.ndarray:
    return (inp.motor_strength - 1.0)[:, None] * 10.0


TERMS: dict[str, Callable[[TermInputs], np.ndarray]] = {
    f.__name__: f
    for f in (
        command,
        gravity_base,
        base_lin_vel,
        base_ang_vel,
        joint_pos,
        joint_vel,
        prev_action,
        leg_phase,
        leg_frequency,
        foot_scan,
        foot_scan_noisy,
        wrench_prediction,
        wrench_prediction_noisy,
        friction,
        foot_contact,
        foot_force,
        external_wrench,
        unobserved_coeffs,
        unobserved_coeffs_norm,
        terrain_normal,
        payload,
        motor_strength,
    )
}


def scan_offsets(radii: tuple[float, ...], points: tuple[int, ...]) -> np.ndarray:
    """(P, 2) the foot centre plus ``points[k]`` evenly spaced points on circle ``radii[k]``."""
    if len(radii) != len(points):
        raise ValueError("scan_radii and scan_points must have the same length")
    out = [np.zeros((1, 2))]
    for r, n in zip(radii, points, strict=True):
        a = np.arange(n) * 2.0 * np.pi / n
        out.append(np.stack([r * np.cos(a), r * np.sin(a)], axis=-1))
    return np.concatenate(out, axis=0)


def compute_group(inp: TermInputs, terms: tuple[str, ...]) -> np.ndarray:
    """Concatenate the named terms into an (N, D) float32 array."""
    unknown = [t for t in terms if t not in TERMS]
    if unknown:
        raise ValueError(f"unknown observation terms {unknown}; available: {sorted(TERMS)}")
    return np.concatenate([TERMS[t](inp) for t in terms], axis=-1).astype(np.float32)


def group_layout(inp: TermInputs, terms: tuple[str, ...]) -> list[tuple[str, int]]:
    """[(term, width), ...] of a group: the layout recorded with each checkpoint."""
    return [(t, int(TERMS[t](inp).shape[-1])) for t in terms]
