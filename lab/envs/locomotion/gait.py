"""Foot trajectory generator (Lee et al. 2020) and analytic ANYmal C leg IK (numpy).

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
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from lab.robot import constants as C

TWO_PI = 2.0 * np.pi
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


def _rot_y(theta: np.ndarray, x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotate (x, z) about +y by theta: x' = x cos + z sin, z' = -x sin + z cos."""
    c, s = np.cos(theta), np.sin(theta)
    return x * c + z * s, -x * s + z * c


def leg_fk(geo: LegGeometry, q: np.ndarray) -> np.ndarray:
    """Foot-sphere centres (N, 4, 3) in the base frame for leg joints q (N, 12)."""
    q = q.reshape(-1, 4, 3)
    q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2]
    sx, sz = geo.kfe_to_foot[:, 0], geo.kfe_to_foot[:, 2]
    tx, tz = geo.hfe_to_kfe[:, 0], geo.hfe_to_kfe[:, 2]
    # sagittal chain in the HAA frame, relative to HFE
    vx, vz = _rot_y(q3, sx, sz)
    vx, vz = vx + tx, vz + tz
    X, Z = _rot_y(q2, vx, vz)
    x = X + geo.haa_to_hfe[:, 0]
    y = np.broadcast_to(geo.lateral, x.shape)
    # HAA rotation about x
    c, s = np.cos(q1), np.sin(q1)
    out = np.stack([x, y * c - Z * s, y * s + Z * c], axis=-1)
    return out + geo.haa


def leg_ik(geo: LegGeometry, foot_base: np.ndarray) -> np.ndarray:
    """Joint angles (N, 12) that put the foot-sphere centres at ``foot_base`` (N, 4, 3).

    Closed form: HAA from the lateral offset d, then a two-link planar solution with the
    knee branch of the nominal stance (front knees negative, hind knees positive).
    Unreachable targets are projected onto the workspace boundary (never NaN).
    """
    r = foot_base - geo.haa
    d = geo.lateral
    ry, rz = r[..., 1], r[..., 2]
    rho2 = np.maximum(ry * ry + rz * rz, d * d + 1e-6)
    zp = -np.sqrt(rho2 - d * d)
    q1 = np.arctan2(rz, ry) - np.arctan2(zp, d)
    q1 = (q1 + np.pi) % TWO_PI - np.pi
    X = r[..., 0] - geo.haa_to_hfe[:, 0]
    Z = zp
    tx, tz = geo.hfe_to_kfe[:, 0], geo.hfe_to_kfe[:, 2]
    sx, sz = geo.kfe_to_foot[:, 0], geo.kfe_to_foot[:, 2]
    L1, L2 = np.hypot(tx, tz), np.hypot(sx, sz)
    D2 = X * X + Z * Z
    # |t + Ry(q3) s|^2 = L1^2 + L2^2 + 2 t.Ry(q3)s ; with t = (0, tz): t.Ry(q3)s =
    # tz (-sx sin q3 + sz cos q3) = -tz L2 cos(q3 - phi) with phi = atan2(sx, -sz)
    if np.any(np.abs(tx) > 1e-9):
        raise ValueError("leg IK assumes the thigh has no x offset")
    phi = np.arctan2(sx, -sz)
    c = np.clip((D2 - L1 * L1 - L2 * L2) / (-2.0 * tz * L2), -1.0, 1.0)
    q3 = phi - geo.sign_x * np.arccos(c)
    vx, vz = _rot_y(q3, sx, sz)
    vx, vz = vx + tx, vz + tz
    q2 = np.arctan2(X, Z) - np.arctan2(vx, vz)
    q2 = (q2 + np.pi) % TWO_PI - np.pi
    return np.stack([q1, q2, q3], axis=-1).reshape(foot_base.shape[0], 12)


def swing_height(phase: np.ndarray, apex: float) -> np.ndarray:
    """Foot lift z(phase) of the trajectory generator (0 in stance, phase <= 0)."""
    t = np.clip(phase, 0.0, np.pi) / (0.5 * np.pi)
    rise = -2.0 * t**3 + 3.0 * t**2
    fall = 2.0 * t**3 - 9.0 * t**2 + 12.0 * t - 4.0
    return apex * np.where(phase <= 0.0, 0.0, np.where(t < 1.0, rise, fall))


def wrap_phase(phase: np.ndarray) -> np.ndarray:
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
    """Vectorised phases + nominal feet for N robots (numpy). Not a policy: it only turns
    actions into joint targets."""

    def __init__(self, cfg: GaitConfig, geo: LegGeometry, num_envs: int):
        self.cfg, self.geo, self.num_envs = cfg, geo, num_envs
        feet = leg_fk(geo, NOMINAL_Q[None])[0]
        feet[:, 2] = -cfg.nominal_base_height + C.FOOT_SPHERE_RADIUS
        self.nominal_feet = feet  # (4, 3) base frame
        self.phase = np.zeros((num_envs, 4))
        self.frequency = np.full((num_envs, 4), cfg.base_frequency)
        self.reset(np.arange(num_envs), np.zeros(num_envs))

    def reset(self, ids: np.ndarray, offset: np.ndarray) -> None:
        self.phase[ids] = wrap_phase(np.asarray(self.cfg.initial_phase)[None] + offset[:, None])
        self.frequency[ids] = self.cfg.base_frequency

    def foot_targets(self) -> np.ndarray:
        """(N, 4, 3) foot-sphere targets in the base frame for the current phases."""
        z = swing_height(self.phase, self.cfg.apex_height)
        out = np.broadcast_to(self.nominal_feet, (self.num_envs, 4, 3)).copy()
        out[..., 2] += z
        return out

    def step(self, action: np.ndarray, dt: float) -> np.ndarray:
        """Advance phases with the action's frequency offsets; return joint targets (N, 12)."""
        a = np.clip(action, -self.cfg.action_clip, self.cfg.action_clip)
        self.frequency = np.maximum(
            self.cfg.base_frequency + self.cfg.frequency_scale * a[:, :4], 0.0
        )
        self.phase = wrap_phase(self.phase + TWO_PI * self.frequency * dt)
        q_tg = leg_ik(self.geo, self.foot_targets())
        return q_tg + self.cfg.residual_scale * a[:, 4:16]
