"""Foot trajectory generator (Lee et al. 2020) and analytic ANYmal C leg IK.

Policy action a (N, 16) = [4 phase-frequency offsets, 12 joint residuals]. Each leg i has
a phase phi_i in [-pi, pi) advanced every policy step by 2 pi (f0 + df_i) dt. A leg swings
while phi_i in (0, pi], with t = phi_i / (pi / 2) and apex height h:

    z(t) = h (-2 t^3 + 3 t^2)            t in [0, 1)
    z(t) = h (2 t^3 - 9 t^2 + 12 t - 4)  t in [1, 2]

and is in stance (z = 0) for phi_i <= 0. The foot target is the nominal foot position in
the base frame raised by z; analytic IK turns it into joint targets, to which the policy's
scaled residuals are added; the joint PD (MuJoCo position actuators) tracks the sum.

Leg geometry (ANYmal C URDF, read off the MuJoCo model in the zero posture, base frame;
s_x = +1 front / -1 hind, s_y = +1 left / -1 right): HAA axis x at A; HFE axis y at
A + (0.0599 s_x, 0.08381 s_y, 0); KFE axis y 0.285 m below HFE and 0.1003 s_y outwards;
foot-sphere centre (0.08795 s_x, 0.01305 s_y, -0.31547) from KFE. ``LegGeometry.from_model``
measures these from the model instead of trusting the numbers above, and a test checks
FK(IK(p)) = p and IK against MuJoCo's own kinematics.

``leg_fk``, ``leg_ik``, ``swing_height`` and ``wrap_phase`` take numpy arrays or torch
tensors (``lab.arrays``); the trajectory generator's own state is numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from lab.arrays import Array, copy, like, namespace
from lab.robot import constants as C

TWO_PI = 2.0 * np.pi
ACTION_DIM = len(C.LEGS) + len(C.LEG_JOINTS)  # 4 phase-frequency offsets, 12 joint residuals
NOMINAL_Q = np.concatenate([C.NOMINAL_LEG_Q[leg] for leg in C.LEGS])  # (12,) stance joints


@dataclass(frozen=True)
class LegGeometry:
    """Per-leg offsets, (4, 3) arrays in the base frame at zero joint angles, legs in
    ``constants.LEGS`` order (LF, RF, LH, RH)."""

    haa: np.ndarray  # HAA anchors
    haa_to_hfe: np.ndarray
    hfe_to_kfe: np.ndarray
    kfe_to_foot: np.ndarray  # to the foot-sphere centre

    @staticmethod
    def from_model(model: mujoco.MjModel) -> LegGeometry:
        """Measure the geometry of a compiled ALMA model (any arm configuration)."""
        data = mujoco.MjData(model)
        data.qpos[:] = 0.0
        data.qpos[3] = 1.0
        mujoco.mj_kinematics(model, data)
        rows = {k: [] for k in ("haa", "hfe", "kfe", "foot")}
        for leg in C.LEGS:
            for key, j in (("haa", "HAA"), ("hfe", "HFE"), ("kfe", "KFE")):
                jid = model.joint(f"{leg}_{j}").id
                axis = data.xaxis[jid]
                expect = [1.0, 0.0, 0.0] if j == "HAA" else [0.0, 1.0, 0.0]
                if not np.allclose(axis, expect, atol=1e-9):
                    raise ValueError(f"{leg}_{j} axis {axis} is not {expect}: IK does not apply")
                rows[key].append(data.xanchor[jid].copy())
            rows["foot"].append(data.geom_xpos[model.geom(f"{leg}_foot").id].copy())
        haa, hfe, kfe, foot = (np.array(rows[k]) for k in ("haa", "hfe", "kfe", "foot"))
        base = data.xpos[model.body("base").id]
        return LegGeometry(haa - base, hfe - haa, kfe - hfe, foot - kfe)

    @property
    def lateral(self) -> np.ndarray:
        """(4,) lateral offset d of the leg plane from the HAA axis (signed, y)."""
        return self.haa_to_hfe[:, 1] + self.hfe_to_kfe[:, 1] + self.kfe_to_foot[:, 1]

    @property
    def sign_x(self) -> np.ndarray:
        return np.sign(self.haa[:, 0])


def _rot_y(theta: Array, x: Array, z: Array) -> tuple[Array, Array]:
    """Rotate (x, z) about +y by theta: x' = x cos + z sin, z' = -x sin + z cos."""
    xp = namespace(theta)
    c, s = xp.cos(theta), xp.sin(theta)
    return x * c + z * s, -x * s + z * c


def leg_fk(geo: LegGeometry, q: Array) -> Array:
    """Foot-sphere centres (N, 4, 3) in the base frame for leg joints q (N, 12)."""
    xp = namespace(q)
    q = q.reshape(-1, 4, 3)
    q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2]
    kfe_to_foot, hfe_to_kfe = like(q, geo.kfe_to_foot), like(q, geo.hfe_to_kfe)
    sx, sz = kfe_to_foot[:, 0], kfe_to_foot[:, 2]
    tx, tz = hfe_to_kfe[:, 0], hfe_to_kfe[:, 2]
    # sagittal chain in the HAA frame, relative to HFE
    vx, vz = _rot_y(q3, sx, sz)
    vx, vz = vx + tx, vz + tz
    X, Z = _rot_y(q2, vx, vz)
    x = X + like(q, geo.haa_to_hfe[:, 0])
    y = xp.broadcast_to(like(q, geo.lateral), x.shape)
    # HAA rotation about x
    c, s = xp.cos(q1), xp.sin(q1)
    out = xp.stack([x, y * c - Z * s, y * s + Z * c], axis=-1)
    return out + like(q, geo.haa)


def leg_ik(geo: LegGeometry, foot_base: Array) -> Array:
    """Joint angles (N, 12) that put the foot-sphere centres at ``foot_base`` (N, 4, 3).

    Closed form: HAA from the lateral offset d, then a two-link planar solution with the
    knee branch of the nominal stance (front knees negative, hind knees positive).
    Unreachable targets are projected onto the workspace boundary (never NaN).
    """
    if np.any(np.abs(geo.hfe_to_kfe[:, 0]) > 1e-9):
        raise ValueError("leg IK assumes the thigh has no x offset")
    xp = namespace(foot_base)
    r = foot_base - like(foot_base, geo.haa)
    d = like(foot_base, geo.lateral)
    ry, rz = r[..., 1], r[..., 2]
    rho2 = xp.maximum(ry * ry + rz * rz, d * d + 1e-6)
    zp = -xp.sqrt(rho2 - d * d)
    q1 = xp.arctan2(rz, ry) - xp.arctan2(zp, d)
    q1 = (q1 + np.pi) % TWO_PI - np.pi
    X = r[..., 0] - like(foot_base, geo.haa_to_hfe[:, 0])
    Z = zp
    hfe_to_kfe, kfe_to_foot = like(foot_base, geo.hfe_to_kfe), like(foot_base, geo.kfe_to_foot)
    tx, tz = hfe_to_kfe[:, 0], hfe_to_kfe[:, 2]
    sx, sz = kfe_to_foot[:, 0], kfe_to_foot[:, 2]
    L1, L2 = xp.hypot(tx, tz), xp.hypot(sx, sz)
    D2 = X * X + Z * Z
    # |t + Ry(q3) s|^2 = L1^2 + L2^2 + 2 t.Ry(q3)s ; with t = (0, tz): t.Ry(q3)s =
    # tz (-sx sin q3 + sz cos q3) = -tz L2 cos(q3 - phi) with phi = atan2(sx, -sz)
    phi = xp.arctan2(sx, -sz)
    c = xp.clip((D2 - L1 * L1 - L2 * L2) / (-2.0 * tz * L2), -1.0, 1.0)
    q3 = phi - like(foot_base, geo.sign_x) * xp.arccos(c)
    vx, vz = _rot_y(q3, sx, sz)
    vx, vz = vx + tx, vz + tz
    q2 = xp.arctan2(X, Z) - xp.arctan2(vx, vz)
    q2 = (q2 + np.pi) % TWO_PI - np.pi
    return xp.stack([q1, q2, q3], axis=-1).reshape(foot_base.shape[0], 12)


def swing_height(phase: Array, apex: float) -> Array:
    """Foot lift z(phase) of the trajectory generator (0 in stance, phase <= 0)."""
    xp = namespace(phase)
    t = xp.clip(phase, 0.0, np.pi) / (0.5 * np.pi)
    rise = -2.0 * t**3 + 3.0 * t**2
    fall = 2.0 * t**3 - 9.0 * t**2 + 12.0 * t - 4.0
    return apex * xp.where(phase <= 0.0, 0.0, xp.where(t < 1.0, rise, fall))


def wrap_phase(phase: Array) -> Array:
    return (phase + np.pi) % TWO_PI - np.pi


@dataclass(frozen=True)
class GaitConfig:
    base_frequency: float = 1.3  # Hz (Lee 2020: ~1.25)
    # Hz per unit action. At 0.5, exploration noise (std 0.6) random-walked the four phases
    # out of the trot within ~5 s: 33 of 64 noisy zero-mean episodes fell in 10 s, vs 14
    # at 0.1 (flat, no wrench); 0.2 keeps a +-0.8 Hz range at the action clip.
    frequency_scale: float = 0.2
    apex_height: float = 0.12  # m swing apex (Lee 2020 clears ~0.2 m)
    residual_scale: float = 0.2  # rad per unit action
    action_clip: float = 4.0
    # m, foot plane below the base origin; the PD sags ~0.1 m under trot, settling near 0.45
    nominal_base_height: float = 0.56
    # trot: LF and RH together, RF and LH half a cycle later
    initial_phase: tuple[float, float, float, float] = (0.0, np.pi, np.pi, 0.0)


class TrajectoryGenerator:
    """Vectorised phases + nominal feet for N robots. Not a policy: it only turns actions
    into joint targets. Its state is numpy arrays, or tensors on ``tensor_like``'s device
    and of its dtype when given one; its inputs are then tensors too."""

    def __init__(self, cfg: GaitConfig, geo: LegGeometry, num_envs: int, tensor_like: Array = None):
        self.cfg, self.geo, self.num_envs = cfg, geo, num_envs
        feet = leg_fk(geo, NOMINAL_Q[None])[0]
        feet[:, 2] = -cfg.nominal_base_height + C.FOOT_SPHERE_RADIUS
        ref = np.zeros(()) if tensor_like is None else tensor_like
        self.nominal_feet = copy(like(ref, feet))  # (4, 3) base frame
        self._initial_phase = copy(like(ref, cfg.initial_phase))
        self.phase = copy(like(ref, np.zeros((num_envs, 4))))
        self.frequency = self.phase + cfg.base_frequency
        self.reset(namespace(ref).arange(num_envs), copy(self.phase[:, 0]))

    def reset(self, ids: Array, offset: Array) -> None:
        self.phase[ids] = wrap_phase(self._initial_phase[None] + offset[:, None])
        self.frequency[ids] = self.cfg.base_frequency

    def foot_targets(self) -> Array:
        """(N, 4, 3) foot-sphere targets in the base frame for the current phases."""
        xp = namespace(self.phase)
        z = swing_height(self.phase, self.cfg.apex_height)
        out = copy(xp.broadcast_to(self.nominal_feet, (self.num_envs, 4, 3)))
        out[..., 2] += z
        return out

    def step(self, action: Array, dt: float) -> Array:
        """Advance phases with the action's frequency offsets; return joint targets (N, 12)."""
        xp = namespace(action)
        a = xp.clip(action, -self.cfg.action_clip, self.cfg.action_clip)
        self.frequency = xp.clip(
            self.cfg.base_frequency + self.cfg.frequency_scale * a[:, :4], 0.0, None
        )
        self.phase = wrap_phase(self.phase + TWO_PI * self.frequency * dt)
        q_tg = leg_ik(self.geo, self.foot_targets())
        return q_tg + self.cfg.residual_scale * a[:, 4:16]
