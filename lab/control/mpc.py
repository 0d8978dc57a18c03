"""Floating-base arm MPC of paper Sec. III-B (eq. 2-3), solved by real-time iteration.

Model (paper eq. 2-3), for an arm of ``n`` joints on ALMA's base::

    x = [p_x, p_y, p_z, r_x, r_y, r_z, theta_1..n, omega_1..n]      (6 + 2n,)
    u = [v_x, v_y, w_z, alpha_1..n]                                    (3 + n,)

    (p_x, p_y)' = R_z(r_z) (v_x, v_y)      p_z' = -kappa_1 (p_z - h_des)
    r_x' = -kappa_2 r_x     r_y' = -kappa_3 r_y     r_z' = w_z
    theta' = omega          omega' = alpha

Frames: ``p`` is the base origin (geometric centre of the trunk) in the world frame;
``(r_x, r_y, r_z)`` = roll, pitch, yaw with ``R_world_base = Rz Ry Rx``
(``lab.robot.casadi_kinematics.rpy_matrix``). The base command ``(v_x, v_y)`` is expressed
in the base *heading* frame (the world frame turned by the yaw only), the frame in which
the locomotion policy reads its command; with roll and pitch near zero it is the base
frame. ``w_z`` is the yaw rate. The paper writes ``p_xy' = v_xy`` without naming the frame;
the heading frame is our choice because it is what the policy tracks.

Discretisation: ``K = nodes`` intervals of ``dt = horizon_s / K`` (default 1 s, 20 nodes),
exact for piecewise-constant inputs except the planar rotation (mid-interval heading)::

    p_xy+ = p_xy + dt R_z(r_z + dt w_z / 2) v_xy
    p_z+  = h_des + (p_z - h_des) exp(-kappa_1 dt),   r_x+ = r_x exp(-kappa_2 dt), ...
    theta+ = theta + dt omega + dt^2 alpha / 2,        omega+ = omega + dt alpha

Cost (a sum of squares, so Gauss-Newton applies); ``p_ee(x)`` is the end-effector position
in the world frame (``lab.robot.casadi_kinematics.ee_world_function``) and ``p_ref,k`` the
caller's target trajectory sampled on the MPC's time grid (a preview of the moving target;
without it a moving target is tracked ~10x worse, shared/DESIGN.md)::

    J = sum_{k=1}^{K} dt [ w_ee |p_ee(x_k) - p_ref,k|^2 + w_q |theta_k - theta_nom|^2
                           + w_omega |omega_k|^2 ]
      + sum_{k=0}^{K-1} dt [ w_v |v_xy,k|^2 + w_wz w_z,k^2 + w_alpha |alpha_k|^2 ]
      + w_ee_terminal |p_ee(x_K) - p_ref,K|^2 + w_omega_terminal |omega_K|^2

Constraints: ``x_0`` fixed to the measured state (``lbx = ubx``, so no limits on ``x_0``);
for ``k >= 1`` the joint position limits (shrunk by ``limit_margin``) and
``|omega| <= omega_max``; ``|alpha| <= alpha_max``, ``|w_z| <= w_z_max``,
``|v_x|, |v_y| <= v_max`` and ``v_x^2 + v_y^2 <= v_max^2`` (the policy's command range).

Solver (shared/DESIGN.md "Arm MPC"; compared with converged IPOPT by ``python -m
lab.bench.mpc``): real-time iteration, one Gauss-Newton SQP step per control tick,
warm-started from the previous plan shifted by the elapsed time. ``nlpsol('sqpmethod')``
with ``qpsol='hpipm'`` (the QP keeps the OCP's stage structure ``w = [x_0, u_0, x_1, ...,
x_K]``, ``g = [gap_0, con_0, gap_1, ...]``; ``mode='speed_abs'``), ``max_iter=1``, no line
search, ``hess_lag`` = ``J_r^T J_r`` of the residual vector (full symmetric matrix),
``error_on_fail=False`` (one iteration always reports "maximum iterations"). The NLP is
built once per arm configuration; a tick changes only numbers (bounds, guess, parameters).

Robustness (``step`` never raises and never returns NaN): non-finite target rows are
replaced by the previous target (or the current end-effector position); targets are
lifted ``ground_clearance`` above the ground (estimated at ``p_z - h_des``) and clamped to
the reachable shell around the shoulder and out of the trunk; a measured joint
state outside the constraint set is clamped into it (positions into the limits, velocities
to those from which the limits can still be kept), so the QP stays feasible; a solve that
fails (exception, non-finite or bound-violating result) returns the previous plan shifted
by the elapsed time. ``MpcResult.status`` says which of these happened.
"""

from __future__ import annotations

import enum
import json
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from functools import cached_property
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from lab.robot import constants as C
from lab.robot.casadi_kinematics import arm_fk_function, ee_world_function
from lab.robot.description import Body, RobotDescription
from lab.robot.pinocchio_model import build_pinocchio
from lab.robot.spatial import rpy_to_matrix

BASE_MODEL_PATH = Path(__file__).resolve().parents[2] / "policies" / "base_model.json"
NB = 6  # base pose block [p_x, p_y, p_z, r_x, r_y, r_z]
NB_U = 3  # base command block [v_x, v_y, w_z]
SOLVERS = ("rti", "ipopt")
_DOC_KEYS = ("source", "date", "notes")  # documentation entries of base_model.json


# ---------------------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BaseModelParams:
    """First-order base model of paper eq. 3, fitted from the locomotion policy's step
    responses and stored in ``policies/base_model.json``.

    ``kappa_1`` (1/s): decay rate of the base height ``p_z`` towards ``h_des`` (m);
    ``kappa_2``, ``kappa_3`` (1/s): decay rates of roll and pitch towards zero.
    """

    kappa_1: float = 5.0
    kappa_2: float = 5.0
    kappa_3: float = 5.0
    h_des: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"BaseModelParams.{f.name} must be a finite number, got {v!r}")
        for name in ("kappa_1", "kappa_2", "kappa_3"):
            if not 0.0 < getattr(self, name) <= 1000.0:
                raise ValueError(
                    f"BaseModelParams.{name} must be in (0, 1000] 1/s, got {getattr(self, name)}"
                )
        if not 0.1 <= self.h_des <= 1.5:
            raise ValueError(f"BaseModelParams.h_des must be in [0.1, 1.5] m, got {self.h_des}")

    def as_array(self) -> np.ndarray:
        """(4,) = [kappa_1, kappa_2, kappa_3, h_des]."""
        return np.array([self.kappa_1, self.kappa_2, self.kappa_3, self.h_des])

    @staticmethod
    def from_dict(d: dict[str, Any]) -> BaseModelParams:
        """Read ``{"kappa": [k1, k2, k3], "h_des": h}`` (what ``lab.eval.fit_base_model``
        writes) or ``kappa_1``, ``kappa_2``, ``kappa_3`` separately. ``source``, ``date``,
        ``notes`` and keys starting with ``_`` are documentation. Raises ValueError for
        anything else, listing the allowed keys."""
        allowed = ["h_des", "kappa", "kappa_1", "kappa_2", "kappa_3"]
        values: dict[str, float] = {}

        def number(key: str, v: Any) -> float:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"base-model key {key!r} must be a number, got {v!r}")
            return float(v)

        for k, v in d.items():
            if k.startswith("_") or k in _DOC_KEYS:
                continue
            if k == "kappa":
                if not isinstance(v, list) or len(v) != 3:
                    raise ValueError(
                        f"'kappa' must be a list [kappa_1, kappa_2, kappa_3], got {v!r}"
                    )
                for i, vi in enumerate(v):
                    values[f"kappa_{i + 1}"] = number(f"kappa[{i}]", vi)
            elif k in allowed:
                values[k] = number(k, v)
            else:
                raise ValueError(f"unknown base-model key {k!r}; allowed: {allowed}")
        return BaseModelParams(**values)

    @staticmethod
    def load(path: str | Path | None = None, strict: bool = False) -> BaseModelParams:
        """Parameters from ``path`` (default ``policies/base_model.json``); the defaults when
        the file does not exist. A malformed file raises ValueError when ``strict``, else
        warns and falls back to the defaults (a bad file never stops the app)."""
        p = Path(path) if path is not None else BASE_MODEL_PATH
        if not p.exists():
            return BaseModelParams()
        try:
            data = json.loads(p.read_text())
            if not isinstance(data, dict):
                raise ValueError("expected a JSON object")
            return BaseModelParams.from_dict(data)
        except ValueError as e:  # json.JSONDecodeError is a ValueError
            msg = f"invalid base model file {p}: {e}"
            if strict:
                raise ValueError(msg) from e
            warnings.warn(msg + "; using the defaults", stacklevel=2)
            return BaseModelParams()


@dataclass(frozen=True)
class MpcWeights:
    """Cost weights of the module docstring's ``J`` (running terms per second)."""

    ee: float = 2000.0  # 1/(m^2 s)
    ee_terminal: float = 500.0  # 1/m^2
    q_dev: float = 0.05  # 1/(rad^2 s): deviation from the nominal posture
    omega: float = 0.5  # 1/((rad/s)^2 s)
    omega_terminal: float = 2.0  # 1/(rad/s)^2
    alpha: float = 2e-3  # 1/((rad/s^2)^2 s)
    v_xy: float = 20.0  # 1/((m/s)^2 s): the base moves when the arm alone falls short
    w_z: float = 10.0  # 1/((rad/s)^2 s)


@dataclass(frozen=True)
class MpcConfig:
    """Horizon, bounds and solver. ``mobile_base`` is the default of ``ArmMpc.mobile_base``
    (False pins the base command to zero: a welded or standing base); it only changes
    bounds, not the built solver. ``solver``: ``"rti"`` (the real-time scheme) or
    ``"ipopt"`` (the same NLP solved to convergence, for comparisons)."""

    horizon_s: float = 1.0
    nodes: int = 20
    weights: MpcWeights = field(default_factory=MpcWeights)
    v_max: float = 0.5  # m/s, |v_xy| (paper Sec. IV: commands up to 0.5 m/s)
    w_z_max: float = 0.5  # rad/s
    omega_max: float = C.ARM_VELOCITY_RAD_S
    alpha_max: float = C.ARM_ACCELERATION_RAD_S2
    limit_margin: float = 0.05  # rad inside the joint ranges
    ground_clearance: float = 0.05  # m above the ground estimate p_z - h_des (flat ground)
    mobile_base: bool = True
    solver: str = "rti"
    qp_iter_max: int = 30  # HPIPM interior-point iterations per QP

    def __post_init__(self) -> None:
        if not self.horizon_s >= 1.0:
            raise ValueError(
                f"horizon_s must be >= 1.0 s (the wrench prediction reaches 0.8 s), "
                f"got {self.horizon_s}"
            )
        if not 4 <= self.nodes <= 200:
            raise ValueError(f"nodes must be in [4, 200], got {self.nodes}")
        if self.solver not in SOLVERS:
            raise ValueError(f"unknown solver {self.solver!r}; choose one of {list(SOLVERS)}")
        for name in ("v_max", "w_z_max", "omega_max", "alpha_max"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.limit_margin < 0.5:
            raise ValueError(f"limit_margin must be in [0, 0.5) rad, got {self.limit_margin}")

    @property
    def dt(self) -> float:
        return self.horizon_s / self.nodes


class MpcStatus(enum.StrEnum):
    """What happened in a tick.

    ``OK``: one RTI step solved. ``TARGET_ADJUSTED``: solved, but the target was clamped
    into the workspace or had non-finite entries replaced. ``STATE_CLAMPED``: solved from a
    measured joint state outside the constraint set, clamped into it. ``FALLBACK``: the
    solve failed; the previous plan, shifted, is returned. ``INVALID_STATE``: the measured
    state was not finite; the previous plan (or a hold) is returned."""

    OK = "ok"
    TARGET_ADJUSTED = "target_adjusted"
    STATE_CLAMPED = "state_clamped"
    FALLBACK = "fallback"
    INVALID_STATE = "invalid_state"


@dataclass(frozen=True)
class MpcResult:
    """One tick's plan; times ``t`` are relative to ``t0`` (the tick's absolute time, s).

    Shapes (K = nodes, n = arm joints): ``t`` (K+1,); ``q``, ``qd`` (K+1, n) planned joint
    positions (rad) and velocities (rad/s); ``qdd`` (K, n) joint accelerations (rad/s^2)
    held over ``[t_k, t_k+1)``; ``base_pose`` (K+1, 6) planned ``[p, roll, pitch, yaw]``
    (world); ``target_w`` (K+1, 3) the (clamped) target the plan tracks (world);
    ``target_error_m`` the distance between the asked and the used target at ``t0``;
    ``base_cmd`` (3,) = ``(v_x, v_y, w_z)`` for the locomotion policy (heading frame, m/s
    and rad/s); ``solve_time_s`` the whole tick (solver and bookkeeping, wall clock) and
    ``cpu_time_s`` the CPU time the tick's thread used (excludes preemption by other
    processes).
    """

    t0: float
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    base_pose: np.ndarray
    base_cmd: np.ndarray
    target_w: np.ndarray
    target_error_m: float
    solve_time_s: float
    cpu_time_s: float
    status: MpcStatus
    message: str = ""
    ee_fn: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = field(
        default=None, repr=False, compare=False
    )

    @property
    def ok(self) -> bool:
        """True when this tick's solve produced the plan (not a fallback)."""
        return self.status in (MpcStatus.OK, MpcStatus.TARGET_ADJUSTED, MpcStatus.STATE_CLAMPED)

    @cached_property
    def ee_w(self) -> np.ndarray:
        """(K+1, 3) planned end-effector positions (world), computed on first access."""
        if self.ee_fn is None:
            return np.full((self.t.shape[0], 3), np.nan)
        return self.ee_fn(self.base_pose, self.q)

    def joint_reference(self, t_abs: float | np.ndarray) -> tuple[np.ndarray, ...]:
        """The plan at absolute time(s) ``t_abs``: ``(q, qd, qdd)``, each (n,) for a scalar
        or (M, n) for M times. Exact for piecewise-constant accelerations:
        ``q(t_k + s) = q_k + s qd_k + s^2 qdd_k / 2``. Times are clamped to
        ``[t0, t0 + horizon]``; non-finite times read the plan's start."""
        ts = np.atleast_1d(np.asarray(t_abs, dtype=float)) - self.t0
        dt = float(self.t[1] - self.t[0])
        K = self.qdd.shape[0]
        ts = np.clip(np.where(np.isfinite(ts), ts, 0.0), 0.0, self.t[-1])
        k = np.minimum((ts / dt).astype(int), K - 1)
        s = (ts - k * dt)[:, None]
        a = self.qdd[k]
        q = self.q[k] + s * self.qd[k] + 0.5 * s * s * a
        qd = self.qd[k] + s * a
        if np.ndim(t_abs) == 0:
            return q[0], qd[0], a[0]
        return q, qd, a


# ---------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------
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
        if desc.arm is None:
            raise ValueError("arm configuration 'none' has no workspace")
        rot = _body_of_joint(desc, desc.arm.joints[0]).pose  # SH_ROT body in the base
        fle = _body_of_joint(desc, desc.arm.joints[1]).pose  # SH_FLE body in SH_ROT's
        shoulder_b = rot.p + rot.R @ fle.p
        dist = []
        for el in np.linspace(-math.pi, math.pi, 73):  # elbow sweep, other joints at zero
            q = np.zeros(len(desc.arm.joints))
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
        r = np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]
        tiny = r < 1e-9
        u = np.where(tiny, np.array([0.0, 0.0, 1.0]), d / np.where(tiny, 1.0, r))
        out = self.shoulder_b + u * np.clip(r, self.r_min, self.r_max + extra_reach)
        inside = np.all((out > self.box_lo) & (out < self.box_hi), axis=1)
        if np.any(inside):
            out[inside, 2] = self.box_hi[2]
        return out


# ---------------------------------------------------------------------------------------
# The MPC
# ---------------------------------------------------------------------------------------
class ArmMpc:
    """The arm MPC for one arm configuration: build once, call ``step`` every tick.

    ``step(base_pose, q, qd, target_w, t)`` takes the measured base pose (6,) (world,
    ``[p, roll, pitch, yaw]``), arm joint positions and velocities (n,), and the target: a
    point (3,) or a trajectory (K+1, 3) sampled at ``mpc.time_grid(t)`` (world frame), and
    returns an ``MpcResult``. It never raises and never returns non-finite numbers.
    """

    def __init__(
        self,
        desc: RobotDescription,
        config: MpcConfig | None = None,
        base_params: BaseModelParams | None = None,
    ) -> None:
        if desc.arm is None:
            raise ValueError(
                "arm configuration 'none' has no arm to plan for; use one of "
                "light, heavy, long, wrist, brick"
            )
        self.desc = desc
        self.config = cfg = config or MpcConfig()
        self.base_params = base_params or BaseModelParams.load()
        self.mobile_base = cfg.mobile_base
        self.n = len(desc.arm.joints)
        self.nx = NB + 2 * self.n
        self.nu = NB_U + self.n
        self.K = cfg.nodes
        self.dt = cfg.dt
        self.t_grid = np.arange(self.K + 1) * self.dt  # (K+1,)
        pin_model = build_pinocchio(desc)
        self.ee_world = ee_world_function(desc, pin_model)
        self.arm_fk = arm_fk_function(desc, pin_model)
        self.workspace = Workspace.of(desc, self.arm_fk)
        joints = {j.name: j for j in desc.joints()}
        limits = np.array([(joints[j].lower, joints[j].upper) for j in desc.arm.joints])
        self.q_lower, self.q_upper = limits[:, 0].copy(), limits[:, 1].copy()
        self.q_lower_mpc = self.q_lower + cfg.limit_margin
        self.q_upper_mpc = self.q_upper - cfg.limit_margin
        self.q_nominal = np.array(desc.arm.rest_q, dtype=float)
        self._shift_cache: dict[float, Any] = {}
        self._build()
        self.reset()

    # -- construction ---------------------------------------------------------------------
    def _build(self) -> None:
        cfg, W, n, K, dt = self.config, self.config.weights, self.n, self.K, self.dt
        nx, nu = self.nx, self.nu
        self._nw = nw = (K + 1) * nx + K * nu
        w = ca.SX.sym("w", nw)
        # Parameters: target trajectory (K+1, 3) row-major (CasADi reshapes column-major,
        # so its columns are p_ref,k), nominal posture (n,), base model (4,).
        n_p = 3 * (K + 1) + n + 4
        p = ca.SX.sym("p", n_p)
        target = ca.reshape(p[0 : 3 * (K + 1)], 3, K + 1)
        q_nom = p[3 * (K + 1) : 3 * (K + 1) + n]
        k1, k2, k3, h_des = (p[3 * (K + 1) + n + i] for i in range(4))
        stride = nx + nu
        X = [w[k * stride : k * stride + nx] for k in range(K + 1)]
        U = [w[k * stride + nx : (k + 1) * stride] for k in range(K)]
        e1, e2, e3 = ca.exp(-k1 * dt), ca.exp(-k2 * dt), ca.exp(-k3 * dt)

        def f_discrete(x: Any, u: Any) -> Any:
            yaw_mid = x[5] + 0.5 * dt * u[2]
            c, s = ca.cos(yaw_mid), ca.sin(yaw_mid)
            th, om, al = x[NB : NB + n], x[NB + n :], u[NB_U:]
            return ca.vertcat(
                x[0] + dt * (c * u[0] - s * u[1]),
                x[1] + dt * (s * u[0] + c * u[1]),
                h_des + (x[2] - h_des) * e1,
                x[3] * e2,
                x[4] * e3,
                x[5] + dt * u[2],
                th + dt * om + 0.5 * dt * dt * al,
                om + dt * al,
            )

        g, res = [], []
        for k in range(K):
            g.append(f_discrete(X[k], U[k]) - X[k + 1])  # gap_k
            g.append(U[k][0] ** 2 + U[k][1] ** 2)  # con_k: |v_xy|^2 <= v_max^2
            res.append(math.sqrt(W.v_xy * dt) * U[k][0:2])
            res.append(math.sqrt(W.w_z * dt) * U[k][2])
            res.append(math.sqrt(W.alpha * dt) * U[k][NB_U:])
        for k in range(1, K + 1):
            x = X[k]
            ee = self.ee_world(x[0:NB], x[NB : NB + n])
            w_ee = W.ee * dt + (W.ee_terminal if k == K else 0.0)
            w_om = W.omega * dt + (W.omega_terminal if k == K else 0.0)
            res.append(math.sqrt(w_ee) * (ee - target[:, k]))
            res.append(math.sqrt(W.q_dev * dt) * (x[NB : NB + n] - q_nom))
            res.append(math.sqrt(w_om) * x[NB + n :])
        r = ca.vertcat(*res)
        gv = ca.vertcat(*g)
        self._ng = gv.shape[0]
        nlp = {"x": w, "p": p, "f": 0.5 * ca.sumsqr(r), "g": gv}

        if cfg.solver == "rti":
            Jr = ca.jacobian(r, w)
            sigma = ca.SX.sym("lam_f")
            lam_g = ca.SX.sym("lam_g", self._ng)
            hess = ca.Function(
                "gauss_newton_hess",
                [w, p, sigma, lam_g],
                [sigma * (Jr.T @ Jr)],
                ["x", "p", "lam_f", "lam_g"],
                ["hess_gamma_x_x"],
            )
            opts: dict[str, Any] = {
                "hess_lag": hess,
                "qpsol": "hpipm",
                "max_iter": 1,
                "max_iter_ls": 0,
                "print_header": False,
                "print_iteration": False,
                "print_status": False,
                "print_time": False,
                "error_on_fail": False,
                "calc_lam_p": False,  # parametric sensitivities: not needed
                "qpsol_options": {
                    "N": K,
                    "nx": [nx] * (K + 1),
                    "nu": [nu] * K + [0],
                    "ng": [1] * K + [0],
                    "print_time": False,
                    "error_on_fail": False,
                    "hpipm": {"mode": "speed_abs", "iter_max": cfg.qp_iter_max},
                },
            }
            self.solver = ca.nlpsol("arm_mpc_rti", "sqpmethod", nlp, opts)
        else:
            opts = {
                "print_time": False,
                "error_on_fail": False,
                "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-8, "max_iter": 200},
            }
            self.solver = ca.nlpsol("arm_mpc_ipopt", "ipopt", nlp, opts)
        # End-effector positions of a whole plan (base poses (K+1, 6), joints (K+1, n)).
        bp, qs = ca.SX.sym("base", K + 1, NB), ca.SX.sym("q", K + 1, n)
        ee_rows = [self.ee_world(bp[k, :].T, qs[k, :].T).T for k in range(K + 1)]
        self._ee_plan = ca.Function("ee_plan", [bp, qs], [ca.vertcat(*ee_rows)])

        # Bounds on the stacked (K+1, nx+nu) layout; x_0 and the base box set per tick.
        Lo = np.full((K + 1, stride), -np.inf)
        Hi = np.full((K + 1, stride), np.inf)
        Lo[1:, NB : NB + n], Hi[1:, NB : NB + n] = self.q_lower_mpc, self.q_upper_mpc
        Lo[1:, NB + n : nx], Hi[1:, NB + n : nx] = -cfg.omega_max, cfg.omega_max
        Lo[:, nx + NB_U :], Hi[:, nx + NB_U :] = -cfg.alpha_max, cfg.alpha_max
        self._bounds: dict[bool, tuple[np.ndarray, np.ndarray]] = {}
        for mobile in (False, True):
            lo, hi = Lo.copy(), Hi.copy()
            v, wz = (cfg.v_max, cfg.w_z_max) if mobile else (0.0, 0.0)
            lo[:, nx : nx + 2], hi[:, nx : nx + 2] = -v, v
            lo[:, nx + 2], hi[:, nx + 2] = -wz, wz
            self._bounds[mobile] = (lo.ravel()[:nw].copy(), hi.ravel()[:nw].copy())
        self._lbg = np.zeros(self._ng)
        self._ubg = np.zeros(self._ng)
        con = np.arange(K) * (nx + 1) + nx
        self._lbg[con], self._ubg[con] = -np.inf, cfg.v_max**2
        # Persistent CasADi inputs: converting numpy arrays at every call cost more than
        # the QP (~0.6 ms a tick here), so constant inputs are converted once and the
        # bounds are updated in place (only their x_0 block changes).
        self._dm_bounds = {m: (ca.DM(lo), ca.DM(hi)) for m, (lo, hi) in self._bounds.items()}
        self._dm_lbg, self._dm_ubg = ca.DM(self._lbg), ca.DM(self._ubg)
        self._dm_lam_x, self._dm_lam_g = ca.DM.zeros(nw), ca.DM.zeros(self._ng)

    # -- plan layout ----------------------------------------------------------------------
    def _split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``w`` -> states X (K+1, nx) and inputs U (K, nu)."""
        Z = np.concatenate([w, np.zeros(self.nu)]).reshape(self.K + 1, self.nx + self.nu)
        return Z[:, : self.nx], Z[: self.K, self.nx :]

    def _join(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        Z = np.concatenate([X, np.vstack([U, np.zeros((1, self.nu))])], axis=1)
        return Z.ravel()[: self._nw].copy()

    def _resting(self, base_pose: np.ndarray, q: np.ndarray) -> np.ndarray:
        X = np.tile(np.concatenate([base_pose, q, np.zeros(self.n)]), (self.K + 1, 1))
        return self._join(X, np.zeros((self.K, self.nu)))

    def _shifted(self, w: np.ndarray, shift_s: float) -> np.ndarray:
        """The plan ``w`` re-sampled ``shift_s`` later on the same grid: joint states on the
        exact piecewise-quadratic trajectory, base states linearly, inputs held; past the
        horizon the plan stays at its final state, at rest."""
        K, n, dt = self.K, self.n, self.dt
        X, U = self._split(w)
        ts = self.t_grid + max(0.0, float(shift_s))
        j = np.minimum((ts / dt).astype(int), K - 1)
        s = (ts - j * dt)[:, None]
        a = U[j, NB_U:]
        Xn = X[j] + (s / dt) * (X[j + 1] - X[j])
        Xn[:, NB : NB + n] = X[j, NB : NB + n] + s * X[j, NB + n :] + 0.5 * s * s * a
        Xn[:, NB + n :] = X[j, NB + n :] + s * a
        Un = U[j[:K]].copy()
        past = ts > K * dt + 1e-9  # (at exactly K dt the last node is still the plan)
        if np.any(past):
            Xn[past] = X[K]
            Xn[past, NB + n :] = 0.0
            Un[past[:K]] = 0.0
        Xn[:, NB : NB + n] = np.clip(Xn[:, NB : NB + n], self.q_lower_mpc, self.q_upper_mpc)
        return self._join(Xn, Un)

    def _shift_matrix(self, shift_s: float) -> Any:
        """Sparse DM ``S`` with ``S w = _shifted(w, shift_s)`` (without the final clip into
        the joint limits, irrelevant for a warm start), cached per shift (0.1 ms steps)."""
        key = round(max(0.0, float(shift_s)), 4)
        S = self._shift_cache.get(key)
        if S is not None:
            return S
        K, n, nx, nu, dt = self.K, self.n, self.nx, self.nu, self.dt
        stride = nx + nu
        rows: list[int] = []
        cols: list[int] = []
        vals: list[float] = []

        def put(r: int, c: int, v: float) -> None:
            if v != 0.0:
                rows.append(r)
                cols.append(c)
                vals.append(v)

        th, om = range(NB, NB + n), range(NB + n, nx)
        for k, t in enumerate(self.t_grid + key):
            rk = k * stride
            if t > K * dt + 1e-9:  # past the horizon: final state at rest, no input
                for i in range(NB + n):
                    put(rk + i, K * stride + i, 1.0)
                continue
            j = min(int(t / dt), K - 1)
            s = t - j * dt
            cj, cj1, cu = j * stride, (j + 1) * stride, j * stride + nx
            for i in range(NB):
                put(rk + i, cj + i, 1.0 - s / dt)
                put(rk + i, cj1 + i, s / dt)
            for a, (i_th, i_om) in enumerate(zip(th, om, strict=True)):
                put(rk + i_th, cj + i_th, 1.0)
                put(rk + i_th, cj + i_om, s)
                put(rk + i_th, cu + NB_U + a, 0.5 * s * s)
                put(rk + i_om, cj + i_om, 1.0)
                put(rk + i_om, cu + NB_U + a, s)
            if k < K:
                for i in range(nu):
                    put(rk + nx + i, cu + i, 1.0)
        S = ca.DM.triplet(rows, cols, ca.DM(vals), self._nw, self._nw)
        if len(self._shift_cache) > 64:
            self._shift_cache.clear()
        self._shift_cache[key] = S
        return S

    # -- state ----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the previous plan (the next ``step`` starts from a resting guess)."""
        self._w_prev: np.ndarray | None = None
        self._w_prev_dm: Any = None  # the same plan as a CasADi DM (solver output)
        self._t_prev: float | None = None
        self._target_prev: np.ndarray | None = None
        self._last: MpcResult | None = None

    @property
    def last_result(self) -> MpcResult | None:
        return self._last

    def time_grid(self, t: float) -> np.ndarray:
        """Absolute times (K+1,) at which ``step(..., t)`` expects the target trajectory."""
        return t + self.t_grid

    def set_nominal(self, q_nominal: np.ndarray) -> None:
        """Nominal posture of the joint-deviation cost (clamped into the limits); ignored
        when not finite or of the wrong size."""
        q = np.asarray(q_nominal, dtype=float).ravel()
        if q.shape == (self.n,) and np.all(np.isfinite(q)):
            self.q_nominal = np.clip(q, self.q_lower_mpc, self.q_upper_mpc)

    def warm_start(self, base_pose: np.ndarray, q: np.ndarray, q_goal: np.ndarray) -> None:
        """Seed the next solve with a rest-to-rest minimum-jerk joint path from ``q`` to
        ``q_goal`` (e.g. the IK solution of the target, ``lab.control.ik``)."""
        b = np.asarray(base_pose, dtype=float).ravel()
        q = np.asarray(q, dtype=float).ravel()
        q_goal = np.asarray(q_goal, dtype=float).ravel()
        if b.shape != (NB,) or q.shape != (self.n,) or q_goal.shape != (self.n,):
            return
        if not (np.all(np.isfinite(b)) and np.all(np.isfinite(q)) and np.all(np.isfinite(q_goal))):
            return
        dq = np.clip(q_goal, self.q_lower_mpc, self.q_upper_mpc) - q
        T = self.t_grid[-1]
        s = (self.t_grid / T)[:, None]
        X, U = self._split(self._resting(b, q))
        X[:, NB : NB + self.n] = q + (10 * s**3 - 15 * s**4 + 6 * s**5) * dq
        X[:, NB + self.n :] = (30 * s**2 - 60 * s**3 + 30 * s**4) / T * dq
        acc = (60 * s - 180 * s**2 + 120 * s**3) / T**2 * dq
        U[:, NB_U:] = np.clip(acc[:-1], -self.config.alpha_max, self.config.alpha_max)
        self._w_prev, self._t_prev, self._w_prev_dm = self._join(X, U), None, None

    # -- per tick -------------------------------------------------------------------------
    def step(
        self,
        base_pose: np.ndarray,
        q: np.ndarray,
        qd: np.ndarray,
        target_w: np.ndarray,
        t: float | None = None,
    ) -> MpcResult:
        """One MPC tick (see the class doc). ``t`` is the absolute time (s); when None the
        tick is one node after the previous one."""
        t_start = (time.perf_counter(), time.thread_time())
        try:
            return self._step(base_pose, q, qd, target_w, t, t_start)
        except Exception as e:  # never raise into the control loop
            return self._fallback(t, t_start, MpcStatus.FALLBACK, f"internal error: {e!r}")

    def _time(self, t: float | None) -> float:
        try:
            if t is not None and math.isfinite(float(t)):
                return float(t)
        except (TypeError, ValueError):
            pass
        return (self._t_prev + self.dt) if self._t_prev is not None else 0.0

    def _clamp_state(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint state inside the constraint set: positions into the (shrunk) limits,
        velocities to ``|omega| <= omega_max`` and to those from which full braking
        (``alpha_max``) stops before a limit, ``omega^2 <= 2 alpha_max d``."""
        cfg = self.config
        q_c = np.clip(q, self.q_lower_mpc, self.q_upper_mpc)
        a = cfg.alpha_max
        up = np.minimum(cfg.omega_max, np.sqrt(2.0 * a * (self.q_upper_mpc - q_c)))
        dn = np.minimum(cfg.omega_max, np.sqrt(2.0 * a * (q_c - self.q_lower_mpc)))
        return q_c, np.clip(qd, -dn, up)

    def _step(
        self,
        base_pose: Any,
        q: Any,
        qd: Any,
        target_w: Any,
        t: float | None,
        t_start: tuple[float, float],
    ) -> MpcResult:
        n = self.n
        t_now = self._time(t)
        try:
            b = np.array(base_pose, dtype=float).reshape(NB)
            q = np.asarray(q, dtype=float).reshape(n)
            qd = np.asarray(qd, dtype=float).reshape(n)
        except (ValueError, TypeError) as e:
            return self._fallback(t_now, t_start, MpcStatus.INVALID_STATE, f"bad state: {e}")
        if not (np.isfinite(b).all() and np.isfinite(q).all() and np.isfinite(qd).all()):
            return self._fallback(t_now, t_start, MpcStatus.INVALID_STATE, "non-finite state")
        # Unwrap the measured yaw next to the previous plan's, so the warm start stays close.
        if self._w_prev is not None:
            b[5] = self._w_prev[5] + math.remainder(b[5] - self._w_prev[5], 2.0 * math.pi)
        q_c, qd_c = self._clamp_state(q, qd)
        status, notes = MpcStatus.OK, []
        target, target_err, adjusted = self._prepare_target(b, q_c, target_w)
        if adjusted:
            status = MpcStatus.TARGET_ADJUSTED
            notes.append(f"target adjusted by {target_err:.3f} m at t0")
        if not (np.array_equal(q_c, q) and np.array_equal(qd_c, qd)):
            status = MpcStatus.STATE_CLAMPED
            notes.append("joint state clamped into the constraint set")

        x0 = np.concatenate([b, q_c, qd_c])
        mobile = bool(self.mobile_base)
        lbw, ubw = self._bounds[mobile]
        lbw[: self.nx] = ubw[: self.nx] = x0
        pvec = np.concatenate([target.ravel(), self.q_nominal, self.base_params.as_array()])
        try:
            x0_dm = ca.DM(x0)
            # Initial guess: the previous plan shifted by the elapsed time.
            if self._w_prev_dm is not None and self._t_prev is not None:
                w0_dm = ca.mtimes(self._shift_matrix(t_now - self._t_prev), self._w_prev_dm)
            elif self._w_prev is not None:
                w0_dm = ca.DM(self._w_prev)
            else:
                w0_dm = ca.DM(self._resting(b, q_c))
            w0_dm[0 : self.nx] = x0_dm
            lb_dm, ub_dm = self._dm_bounds[mobile]
            lb_dm[0 : self.nx] = x0_dm
            ub_dm[0 : self.nx] = x0_dm
            args = [w0_dm, ca.DM(pvec), lb_dm, ub_dm, self._dm_lbg, self._dm_ubg]
            out = self.solver.call([*args, self._dm_lam_x, self._dm_lam_g])
            w = out[0].full().ravel()
        except Exception as e:  # CasADi raises RuntimeError on internal failures
            return self._fallback(t_now, t_start, MpcStatus.FALLBACK, f"solver raised: {e}")
        if not np.isfinite(w).all() or np.any(w < lbw - 1e-3) or np.any(w > ubw + 1e-3):
            return self._fallback(t_now, t_start, MpcStatus.FALLBACK, "solve not finite/feasible")
        w = np.minimum(np.maximum(w, lbw), ubw)
        self._w_prev, self._t_prev, self._target_prev = w, t_now, target
        self._w_prev_dm = out[0]
        res = self._result(w, t_now, target, target_err, t_start, status, "; ".join(notes))
        self._last = res
        return res

    def _prepare_target(
        self, b: np.ndarray, q: np.ndarray, target_w: Any
    ) -> tuple[np.ndarray, float, bool]:
        """(K+1, 3) world target: non-finite rows replaced, lifted above the ground, then
        clamped into the workspace around the *current* base. Returns it, the distance
        asked -> used at ``t0`` (0 when the asked point was not finite) and whether
        anything changed."""
        K = self.K
        try:
            tg = np.array(target_w, dtype=float)
            if tg.shape == (3,):
                tg = np.tile(tg, (K + 1, 1))
            elif tg.shape != (K + 1, 3):
                tg = np.full((K + 1, 3), np.nan)
        except (ValueError, TypeError):
            tg = np.full((K + 1, 3), np.nan)
        asked0 = tg[0].copy()
        finite = np.isfinite(tg).all(axis=1)
        adjusted = not bool(finite.all())
        if adjusted:
            if self._target_prev is not None:
                fill = self._target_prev
            else:
                fill = np.tile(np.asarray(self.ee_world(b, q)).ravel(), (K + 1, 1))
            tg[~finite] = fill[~finite]
        # Above the ground (flat-ground estimate from the base height), then the shell and
        # the trunk: both move points towards the shoulder or up, never below the floor.
        lifted = tg.copy()
        floor_z = b[2] - self.base_params.h_des + self.config.ground_clearance
        lifted[:, 2] = np.maximum(lifted[:, 2], floor_z)
        R = rpy_to_matrix(b[3:6])
        p_b = (lifted - b[0:3]) @ R
        extra = self.config.v_max * self.config.horizon_s if self.mobile_base else 0.0
        out = b[0:3] + self.workspace.clamp_base(p_b, extra) @ R.T
        moved = float(np.abs(out - tg).max())
        adjusted = adjusted or moved > 1e-9
        err = float(np.linalg.norm(out[0] - asked0)) if np.isfinite(asked0).all() else 0.0
        return out, err, adjusted

    def _ee_of_plan(self, base_pose: np.ndarray, q: np.ndarray) -> np.ndarray:
        return np.asarray(self._ee_plan(base_pose, q))

    def _result(
        self,
        w: np.ndarray,
        t_now: float,
        target: np.ndarray,
        target_err: float,
        t_start: tuple[float, float],
        status: MpcStatus,
        message: str,
    ) -> MpcResult:
        n, cfg = self.n, self.config
        X, U = self._split(w)
        cmd = U[0, 0:NB_U].copy()
        speed = math.hypot(cmd[0], cmd[1])
        if speed > cfg.v_max:  # the linearised disc constraint can overshoot for one tick
            cmd[0:2] *= cfg.v_max / speed
        cmd[2] = min(max(cmd[2], -cfg.w_z_max), cfg.w_z_max)
        return MpcResult(
            t0=t_now,
            t=self.t_grid.copy(),
            q=X[:, NB : NB + n].copy(),
            qd=X[:, NB + n :].copy(),
            qdd=U[:, NB_U:].copy(),
            base_pose=X[:, 0:NB].copy(),
            base_cmd=cmd,
            target_w=target.copy(),
            target_error_m=target_err,
            solve_time_s=time.perf_counter() - t_start[0],
            cpu_time_s=time.thread_time() - t_start[1],
            status=status,
            message=message,
            ee_fn=self._ee_of_plan,
        )

    def _fallback(
        self, t: float | None, t_start: tuple[float, float], status: MpcStatus, msg: str
    ) -> MpcResult:
        """The previous plan shifted to ``t`` with the base at rest (or, before any plan, a
        hold at the nominal posture)."""
        t_now = self._time(t)
        if self._w_prev is not None:
            shift = t_now - self._t_prev if self._t_prev is not None else 0.0
            w = self._shifted(self._w_prev, shift)
        else:
            b = np.array([0.0, 0.0, self.base_params.h_des, 0.0, 0.0, 0.0])
            w = self._resting(b, self.q_nominal)
        X, U = self._split(w)
        U[:, 0:NB_U] = 0.0  # a fallback plan never drives the base
        w = self._join(X, U)
        self._w_prev, self._t_prev, self._w_prev_dm = w, t_now, None
        target = self._target_prev
        if target is None:
            target = self._ee_of_plan(X[:, 0:NB], X[:, NB : NB + self.n])
        res = self._result(w, t_now, target, 0.0, t_start, status, msg)
        self._last = res
        return res
