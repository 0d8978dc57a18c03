"""Observation terms: small pure functions of ``TermInputs``, named like their config keys.

Groups (``ObservationConfig.groups``) concatenate terms. ``proprio`` follows Lee 2020 /
Miki 2022 (base twist, gravity, joints, previous action, leg phases, command);
``height_scan`` samples the terrain on circles around each foot; ``wrench`` is paper eq. 6,
``o_w = [w_0, w_0.2, ..., w_0.8 (base frame), command, v_base, w_base]``; ``privileged``
holds what only the simulator knows (teacher). The ``*_noisy`` groups are the student's.

Scales bring every term to O(1): forces / 100 N, torques / 50 Nm, as in ``SCALES``.

Terms take numpy arrays or torch tensors alike (``lab.arrays``): the inputs of one call
are all of one kind, and so is the output.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from lab.arrays import Array, as_float, as_float32, like, namespace, uniform, zeros
from lab.envs.locomotion.gait import NOMINAL_Q
from lab.envs.locomotion.state import LocoState

FORCE_SCALE = 100.0  # N
TORQUE_SCALE = 50.0  # Nm
WRENCH_SCALE = np.array([FORCE_SCALE] * 3 + [TORQUE_SCALE] * 3)


class HeightLookup(Protocol):
    """Terrain height interface: ``lab.terrain.HeightField`` or ``FlatGround``."""

    def height_at(self, xy: Array) -> Array: ...

    def normal_at(self, xy: Array) -> Array: ...


class FlatGround:
    def __init__(self, z: float = 0.0):
        self.z = z

    def height_at(self, xy: Array) -> Array:
        return zeros(xy, tuple(xy.shape[:-1])) + self.z

    def normal_at(self, xy: Array) -> Array:
        out = zeros(xy, (*xy.shape[:-1], 3))
        out[..., 2] = 1.0
        return out


@dataclass
class TermInputs:
    """What the terms read besides the robot state (all (N, ...), numpy arrays or torch
    tensors; ``rng`` a ``numpy.random.Generator`` or a ``torch.Generator`` to match)."""

    state: LocoState
    command: Array  # (N, 3) v_x, v_y (base frame), w_z
    action: Array  # (N, 16) last action
    prev_action: Array  # (N, 16)
    prev_prev_action: Array  # (N, 16)
    phase: Array  # (N, 4) leg phases in [-pi, pi)
    frequency: Array  # (N, 4) leg frequencies (Hz)
    swing_height: Array  # (N, 4) trajectory-generator foot lift (m)
    wrench_pred_b: Array  # (N, 5, 6) predicted wrench on the base, base frame
    wrench_pred_noisy_b: Array  # (N, 5, 6) the student's noisy copy
    external_wrench_b: Array  # (N, 6) total wrench applied now (observed + unobserved)
    unobserved_coeffs: Array  # (N, 6) v_force (kg), v_torque (kg m^2)
    friction: Array  # (N,)
    payload: Array  # (N, 4) extra mass (kg), COM offset (m)
    motor_strength: Array  # (N,)
    terrain: HeightLookup
    scan_offsets: Array  # (P, 2) scan points around a foot, yaw-aligned frame
    rng: Any  # numpy.random.Generator (arrays) or torch.Generator (tensors)
    noise: dict[str, float] = field(default_factory=dict)  # term -> uniform noise amplitude
    foot_radius: float = 0.03


def _noisy(x: Array, inp: TermInputs, key: str) -> Array:
    amp = inp.noise.get(key, 0.0)
    if amp <= 0.0:
        return x
    return x + uniform(inp.rng, -amp, amp, x)


def command(inp: TermInputs) -> Array:
    return inp.command * 2.0


def gravity_base(inp: TermInputs) -> Array:
    return _noisy(inp.state.gravity_b, inp, "gravity")


def base_lin_vel(inp: TermInputs) -> Array:
    return _noisy(inp.state.lin_vel_b, inp, "lin_vel") * 2.0


def base_ang_vel(inp: TermInputs) -> Array:
    return _noisy(inp.state.ang_vel_b, inp, "ang_vel") * 0.25


def joint_pos(inp: TermInputs) -> Array:
    return _noisy(inp.state.q - like(inp.state.q, NOMINAL_Q), inp, "joint_pos")


def joint_vel(inp: TermInputs) -> Array:
    return _noisy(inp.state.qd, inp, "joint_vel") * 0.05


def prev_action(inp: TermInputs) -> Array:
    return inp.action


def leg_phase(inp: TermInputs) -> Array:
    xp = namespace(inp.phase)
    return xp.concatenate([xp.sin(inp.phase), xp.cos(inp.phase)], axis=-1)


def leg_frequency(inp: TermInputs) -> Array:
    return inp.frequency - 1.3


def scan_points_w(inp: TermInputs) -> Array:
    """(N, 4, P, 2) world xy of the scan points around each foot (yaw-aligned circles)."""
    yaw = inp.state.yaw
    xp = namespace(yaw)
    c, s = xp.cos(yaw), xp.sin(yaw)
    off = like(yaw, inp.scan_offsets)  # a tensor already in the env's (device) terms
    ox = c[:, None] * off[None, :, 0] - s[:, None] * off[None, :, 1]
    oy = s[:, None] * off[None, :, 0] + c[:, None] * off[None, :, 1]
    feet = inp.state.foot_pos_w[:, :, None, 0:2]
    return feet + xp.stack([ox, oy], axis=-1)[:, None]


def _foot_scan(inp: TermInputs) -> Array:
    pts = scan_points_w(inp)
    h = inp.terrain.height_at(pts)
    sole = inp.state.foot_pos_w[:, :, 2:3] - inp.foot_radius
    return namespace(h).clip(sole - h, -1.0, 1.0).reshape(inp.state.num, -1)


def foot_scan(inp: TermInputs) -> Array:
    return _foot_scan(inp)


def foot_scan_noisy(inp: TermInputs) -> Array:
    return _noisy(_foot_scan(inp), inp, "scan")


def wrench_prediction(inp: TermInputs) -> Array:
    """(N, 30): w_0 ... w_0.8 in the base frame (paper eq. 6), scaled."""
    w = inp.wrench_pred_b
    return (w / like(w, WRENCH_SCALE)).reshape(inp.state.num, -1)


def wrench_prediction_noisy(inp: TermInputs) -> Array:
    w = inp.wrench_pred_noisy_b
    return (w / like(w, WRENCH_SCALE)).reshape(inp.state.num, -1)


def friction(inp: TermInputs) -> Array:
    return inp.friction[:, None]


def foot_contact(inp: TermInputs) -> Array:
    return as_float(inp.state.foot_contact, inp.state.q)


def foot_force(inp: TermInputs) -> Array:
    xp = namespace(inp.state.R_wb)
    f_b = xp.einsum("nji,nkj->nki", inp.state.R_wb, inp.state.foot_force_w)
    return xp.clip(f_b / 300.0, -3.0, 3.0).reshape(inp.state.num, -1)


def external_wrench(inp: TermInputs) -> Array:
    return inp.external_wrench_b / like(inp.external_wrench_b, WRENCH_SCALE)


def unobserved_coeffs(inp: TermInputs) -> Array:
    c = inp.unobserved_coeffs
    return c / like(c, [10.0] * 3 + [2.0] * 3)


def unobserved_coeffs_norm(inp: TermInputs) -> Array:
    """|v_force| and |v_torque| (paper eq. 10, L_w2 target)."""
    c = inp.unobserved_coeffs
    xp = namespace(c)
    return xp.stack(
        [xp.linalg.norm(c[:, 0:3], axis=-1) / 10.0, xp.linalg.norm(c[:, 3:6], axis=-1) / 2.0],
        axis=-1,
    )


def terrain_normal(inp: TermInputs) -> Array:
    n_w = inp.terrain.normal_at(inp.state.foot_pos_w[:, :, 0:2])
    n_b = namespace(n_w).einsum("nji,nkj->nki", inp.state.R_wb, n_w)
    return n_b.reshape(inp.state.num, -1)


def payload(inp: TermInputs) -> Array:
    return inp.payload * like(inp.payload, [0.2, 10.0, 10.0, 10.0])


def motor_strength(inp: TermInputs) -> Array:
    return (inp.motor_strength - 1.0)[:, None] * 10.0


TERMS: dict[str, Callable[[TermInputs], Array]] = {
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


def compute_group(inp: TermInputs, terms: tuple[str, ...]) -> Array:
    """Concatenate the named terms into an (N, D) float32 array (or tensor)."""
    unknown = [t for t in terms if t not in TERMS]
    if unknown:
        raise ValueError(f"unknown observation terms {unknown}; available: {sorted(TERMS)}")
    parts = [TERMS[t](inp) for t in terms]
    xp = namespace(parts[0])
    return as_float32(xp.concatenate(parts, axis=-1))


def group_layout(inp: TermInputs, terms: tuple[str, ...]) -> list[tuple[str, int]]:
    """[(term, width), ...] of a group: the layout recorded with each checkpoint."""
    return [(t, int(TERMS[t](inp).shape[-1])) for t in terms]
