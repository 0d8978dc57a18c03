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
in the base *heading* frame (world frame rotated by the yaw only), the frame in which the
locomotion policy reads its command; with roll and pitch near zero it is the base frame.
``w_z`` is the yaw rate. The paper writes ``p_xy' = v_xy`` without saying the frame; the
heading frame is our choice because it is what the policy tracks.

Discretisation (``nodes`` intervals of ``dt = horizon_s / nodes``), exact for piecewise
constant inputs except the planar rotation, which uses the mid-interval heading::

    p_xy+ = p_xy + dt R_z(r_z + dt w_z / 2) v_xy
    p_z+  = h_des + (p_z - h_des) exp(-kappa_1 dt),   r_x+ = r_x exp(-kappa_2 dt), ...
    theta+ = theta + dt omega + dt^2 alpha / 2,        omega+ = omega + dt alpha

Cost (a sum of squares, so Gauss-Newton applies), with ``p_ee(x)`` the end-effector
position in the world frame (``ee_world_function``) and ``p_ref,k`` the caller's target
trajectory sampled on the MPC's time grid (a preview of the moving target)::

    J = sum_{k=1}^{K} dt [ w_ee |p_ee(x_k) - p_ref,k|^2 + w_q |theta_k - theta_nom|^2
                           + w_omega |omega_k|^2 ]
      + sum_{k=0}^{K-1} dt [ w_v |v_xy,k|^2 + w_wz w_z,k^2 + w_alpha |alpha_k|^2 ]
      + w_ee_terminal |p_ee(x_K) - p_ref,K|^2 + w_omega_terminal |omega_K|^2

Constraints: ``x_0`` fixed to the measured state (``lbx = ubx``); for ``k >= 1`` the joint
position limits (shrunk by ``limit_margin``) and ``|omega| <= omega_max``;
``|alpha| <= alpha_max``, ``|w_z| <= w_z_max``, ``|v_x|, |v_y| <= v_max`` and
``v_x^2 + v_y^2 <= v_max^2`` (the policy's command range, paper Sec. IV).

Solver (shared/DESIGN.md, "Arm MPC"; our benchmark in ``lab.bench.mpc --compare``):
real-time iteration, i.e. one Gauss-Newton SQP step per control tick, warm-started from
the previous plan shifted by the elapsed time. ``nlpsol('sqpmethod')`` with
``qpsol='hpipm'`` (the QP keeps the OCP's stage structure; ``mode='speed_abs'``),
``max_iter=1``, ``hess_lag`` = ``J_r^T J_r`` of the residual vector (full symmetric
matrix), no line search, ``error_on_fail=False`` (one iteration always reports "maximum
iterations"). The NLP is built once per arm configuration; a tick changes only the
numbers (bounds, initial guess, parameters).

Robustness (never raises from ``step``, never returns NaN): non-finite target rows are
replaced by the previous target (or the current end-effector position); targets are
clamped to the reachable shell around the shoulder and out of the trunk; the measured
joint state is clamped into the constraint set so the problem stays feasible; a solve that
fails (exception, non-finite or limit-violating result) returns the previous plan shifted
by the elapsed time. ``MpcResult.status`` says which of these happened.
"""

from __future__ import annotations

import enum
import json
import math
import time
import warnings
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from lab.robot import constants as C
from lab.robot.casadi_kinematics import ee_world_function, rpy_matrix
from lab.robot.description import RobotDescription
from lab.robot.pinocchio_model import build_pinocchio

BASE_MODEL_PATH = Path(__file__).resolve().parents[2] / "policies" / "base_model.json"
NB = 6  # base pose block [p_x, p_y, p_z, r_x, r_y, r_z]
NB_U = 3  # base command block [v_x, v_y, w_z]


# ---------------------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BaseModelParams:
    """First-order base model of paper eq. 3, fitted from the locomotion policy's step
    responses (``policies/base_model.json``).

    ``kappa_1`` (1/s): base height ``p_z`` decay towards ``h_des`` (m);
    ``kappa_2``, ``kappa_3`` (1/s): roll and pitch decay towards zero.
    """

    kappa_1: float = 5.0
    kappa_2: float = 5.0
    kappa_3: float = 5.0
    h_des: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"BaseModelParams.{f.name} must be a finite number, got {v!r}")
        for name in ("kappa_1", "kappa_2", "kappa_3"):
            if not 0.0 < getattr(self, name) <= 1000.0:
                raise ValueError(
                    f"BaseModelParams.{name} must be in (0, 1000] 1/s, got {getattr(self, name)}"
                )
        if not 0.1 <= self.h_des <= 1.5:
            raise ValueError(f"BaseModelParams.h_des must be in [0.1, 1.5] m, got {self.h_des}")

    def as_array(self) -> np.ndarray:
        return np.array([self.kappa_1, self.kappa_2, self.kappa_3, self.h_des])

    @staticmethod
    def from_dict(d: dict[str, Any]) -> BaseModelParams:
        """Read ``kappa_1..3`` and ``h_des``; keys starting with ``_`` or named ``source``,
        ``notes`` are documentation and ignored. Raises ValueError for other keys."""
        allowed = {f.name for f in fields(BaseModelParams)}
        values = {}
        for k, v in d.items():
            if k.startswith("_") or k in ("source", "notes", "fitted_from", "units"):
                continue
            if k not in allowed:
                raise ValueError(f"unknown base-model key {k!r}; allowed: {sorted(allowed)}")
            values[k] = float(v)
        return BaseModelParams(**values)

    @staticmethod
    def load(path: str | Path | None = None, strict: bool = False) -> BaseModelParams:
        """Parameters from ``path`` (default ``policies/base_model.json``); the defaults when
        the file does not exist. A malformed file raises ValueError when ``strict``, else
        warns and falls back to the defaults (bad files never stop the app)."""
        p = Path(path) if path is not None else BASE_MODEL_PATH
        if not p.exists():
            return BaseModelParams()
        try:
            data = json.loads(p.read_text())
            if not isinstance(data, dict):
                raise ValueError("expected a JSON object")
            return BaseModelParams.from_dict(data)
        except (ValueError, TypeError) as e:
            msg = f"invalid base model file {p}: {e}"
            if strict:
                raise ValueError(msg) from e
            warnings.warn(msg + "; using the defaults", stacklevel=2)
            return BaseModelParams()


@dataclass(frozen=True)
class MpcWeights:
    """Cost weights (per second of horizon for the running terms, see the module doc)."""

    ee: float = 2000.0  # 1/(m^2 s)
    ee_terminal: float = 500.0  # 1/m^2
    q_dev: float = 0.05  # 1/(rad^2 s), joint deviation from the nominal posture
    omega: float = 0.5  # 1/((rad/s)^2 s)
    omega_terminal: float = 2.0
    alpha: float = 2e-3  # 1/((rad/s^2)^2 s)
    v_xy: float = 20.0  # 1/((m/s)^2 s): the base moves only when the arm alone falls short
    w_z: float = 10.0


@dataclass(frozen=True)
class MpcConfig:
    """Horizon, bounds and solver settings. ``mobile_base=False`` pins the base command to
    zero (base welded in tests, or a standing robot): it changes only the bounds, not the
    built solver."""

    horizon_s: float = 1.0
    nodes: int = 20
    weights: MpcWeights = field(default_factory=MpcWeights)
    v_max: float = 0.5  # m/s, |v_xy| (paper Sec. IV: commands up to 0.5 m/s)
    w_z_max: float = 0.5  # rad/s
    omega_max: float = C.ARM_VELOCITY_RAD_S
    alpha_max: float = C.ARM_ACCELERATION_RAD_S2
    limit_margin: float = 0.05  # rad inside the joint ranges
    mobile_base: bool = True
    solver: str = "rti"  # "rti" (SQP+HPIPM, one iteration) | "ipopt" (converged, reference)
    qp_iter_max: int = 30

    def __post_init__(self) -> None:
        if not self.horizon_s >= 1.0:
            raise ValueError(
                f"horizon_s must be >= 1.0 s (the wrench prediction reaches 0.8 s), "
                f"got {self.horizon_s}"
            )
        if not 4 <= self.nodes <= 200:
            raise ValueError(f"nodes must be in [4, 200], got {self.nodes}")
        if self.solver not in SOLVERS:
            raise ValueError(f"unknown solver {self.solver!r}; choose one of {SOLVERS}")
        for name in ("v_max", "w_z_max", "omega_max", "alpha_max"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")

    @property
    def dt(self) -> float:
        return self.horizon_s / self.nodes


SOLVERS = ("rti", "ipopt")


class MpcStatus(enum.StrEnum):
    """What happened in a tick. ``OK``: one RTI step solved; ``TARGET_ADJUSTED``: solved, but
    the target was clamped or had non-finite entries replaced; ``STATE_CLAMPED``: solved
    from a measured state outside the constraint set (clamped into it); ``FALLBACK``: the
    solve failed and the previous plan, shifted, is returned; ``INVALID_STATE``: the
    measured state was not finite, the previous plan (or a hold) is returned."""

    OK = "ok"
    TARGET_ADJUSTED = "target_adjusted"
    STATE_CLAMPED = "state_clamped"
    FALLBACK = "fallback"
    INVALID_STATE = "invalid_state"


@dataclass(frozen=True)
class MpcResult:
    """One tick's plan. Times are relative to ``t0`` (absolute time of the tick, s).

    Shapes (K = nodes, n = arm joints): ``t`` (K+1,), ``q``/``qd`` (K+1, n) joint
    positions (rad) and velocities, ``qdd`` (K, n) joint accelerations held over
    ``[t_k, t_k+1)``, ``base_pose`` (K+1, 6) planned ``[p, roll, pitch, yaw]``,
    ``ee_w`` (K+1, 3) planned end-effector position (world), ``target_w`` (K+1, 3) the
    (clamped) target the plan tracked, ``target_error_m`` distance between the asked and
    the used target at ``t0``. ``base_cmd`` (3,) = ``(v_x, v_y, w_z)`` for the locomotion
    policy, heading frame (m/s, rad/s).
    """

    t0: float
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    base_pose: np.ndarray
    base_cmd: np.ndarray
    ee_w: np.ndarray
    target_w: np.ndarray
    target_error_m: float
    solve_time_s: float
    status: MpcStatus
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.status in (MpcStatus.OK, MpcStatus.TARGET_ADJUSTED, MpcStatus.STATE_CLAMPED)

    @property
    def horizon_s(self) -> float:
        return float(self.t[-1])

    def joint_reference(self, t_abs: float | np.ndarray) -> tuple[np.ndarray, ...]:
        """Plan at absolute time(s) ``t_abs``: ``(q, qd, qdd)``, each (n,) for a scalar time
        or (M, n) for M times. Exact for the plan's piecewise-constant accelerations:
        ``q(t_k + s) = q_k + s qd_k + s^2 qdd_k / 2``. Times are clamped to the horizon
        (after it the plan holds ``q_K`` at rest)."""
        ts = np.atleast_1d(np.asarray(t_abs, dtype=float)) - self.t0
        dt = self.t[1] - self.t[0]
        K = self.qdd.shape[0]
        ts = np.where(np.isfinite(ts), ts, 0.0)
        ts = np.clip(ts, 0.0, self.t[-1])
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
def rpy_from_matrix(R: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) with ``R = Rz(yaw) Ry(pitch) Rx(roll)``, pitch in [-pi/2, pi/2]."""
    R = np.asarray(R, dtype=float)
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    return np.array([roll, pitch, yaw])


def base_pose_from(p_world: np.ndarray, R_world_base: np.ndarray) -> np.ndarray:
    """MPC base pose (6,) = [p_x, p_y, p_z, roll, pitch, yaw] from a position and rotation."""
    return np.concatenate(
        [np.asarray(p_world, dtype=float).reshape(3), rpy_from_matrix(R_world_base)]
    )


def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rpy_np(rpy: np.ndarray) -> np.ndarray:
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp = math.cos(r), math.sin(r), math.cos(p), math.sin(p)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    return _rz(y) @ Ry @ Rx


@dataclass(frozen=True)
class Workspace:
    """Where the end-effector can go, in the base frame: a spherical shell around the
    shoulder pivot (the SH_FLE joint, which lies on the SH_ROT axis) with radii
    ``[r_min, r_max]``, minus the trunk box ``[box_lo, box_hi]`` (base collision boxes plus
    a margin). A cheap safety clamp; ``lab.control.ik`` gives the exact reachable point."""

    shoulder_b: np.ndarray  # (3,)
    r_min: float
    r_max: float
    box_lo: np.ndarray  # (3,)
    box_hi: np.ndarray  # (3,)

    @staticmethod
    def of(desc: RobotDescription, fk: ca.Function, margin: float = 0.03) -> Workspace:
        assert desc.arm is not None
        n = len(desc.arm.joints)
        # Joint origins from the description (every joint sits at its body origin).
        shoulder = _body_of_joint(desc, desc.arm.joints[1]).pose.p  # in the SH_ROT body
        rot = _body_of_joint(desc, desc.arm.joints[0]).pose  # SH_ROT body in the base
        shoulder_b = rot.p + rot.R @ shoulder
        # Reach: distance shoulder -> EE over a grid of the elbow angle (other joints 0).
        d = []
        for el in np.linspace(-math.pi, math.pi, 73):
            q = np.zeros(n)
            q[2] = el
            p = np.asarray(fk(q)[0]).ravel()
            d.append(np.linalg.norm(p - shoulder_b))
        lo, hi = _trunk_box(desc)
        return Workspace(
            shoulder_b=shoulder_b,
            r_min=float(min(d)) + margin,
            r_max=float(max(d)) - margin,
            box_lo=lo - margin,
            box_hi=hi + margin,
        )

    def clamp_base(self, p_b: np.ndarray, extra_reach: float = 0.0) -> np.ndarray:
        """Clamp base-frame points (M, 3) into the shell (outer radius ``r_max +
        extra_reach``) and out of the trunk box (lifted above its top)."""
        d = p_b - self.shoulder_b
        r = np.linalg.norm(d, axis=-1, keepdims=True)
        safe = np.where(r > 1e-9, r, 1.0)
        u = np.where(r > 1e-9, d / safe, np.array([0.0, 0.0, 1.0]))
        r_c = np.clip(r, self.r_min, self.r_max + extra_reach)
        out = self.shoulder_b + u * r_c
        inside = np.all((out > self.box_lo) & (out < self.box_hi), axis=-1)
        out[inside, 2] = self.box_hi[2]
        return out


def _body_of_joint(desc: RobotDescription, joint: str):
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


# ---------------------------------------------------------------------------------------
# The MPC
# ---------------------------------------------------------------------------------------
class ArmMpc:
    """The arm MPC for one arm configuration: build once, call ``step`` every tick.

    ``step(base_pose, q, qd, target_w, t)`` takes the measured base pose (6,) (world,
    ``[p, roll, pitch, yaw]``), joint positions/velocities (n,), and the target: a point
    (3,) or a trajectory (K+1, 3) sampled at ``t + mpc.t_grid`` (world frame), and returns
    an ``MpcResult``. It never raises and never returns non-finite numbers.
    """

    def __init__(
        self,
        desc: RobotDescription,
        config: MpcConfig | None = None,
        base_params: BaseModelParams | None = None,
    ) -> None:
        if desc.arm is None:
            raise ValueError(
                "arm configuration 'none' has no arm to plan for; choose one of "
                "light, heavy, long, wrist, brick"
            )
        self.desc = desc
        self.config = config or MpcConfig()
        self.base_params = base_params or BaseModelParams.load()
        self.n = len(desc.arm.joints)
        self.nx = NB + 2 * self.n
        self.nu = NB_U + self.n
        cfg = self.config
        self.K = cfg.nodes
        self.dt = cfg.dt
        self.t_grid = np.arange(self.K + 1) * self.dt  # (K+1,)
        pin_model = build_pinocchio(desc)
        self.ee_world = ee_world_function(desc, pin_model)
        from lab.robot.casadi_kinematics import arm_fk_function

        self._fk = arm_fk_function(desc, pin_model)
        self.workspace = Workspace.of(desc, self._fk)
        self.q_lower = np.array([C.ARM_JOINT_LIMITS[j][0] for j in desc.arm.joints])
        self.q_upper = np.array([C.ARM_JOINT_LIMITS[j][1] for j in desc.arm.joints])
        self.q_nominal = np.array(desc.arm.rest_q, dtype=float)
        self._build()
        self.reset()

    # -- construction ---------------------------------------------------------------------
    def _offsets(self) -> tuple[list[int], list[int]]:
        """Start index of x_k (k = 0..K) and u_k (k = 0..K-1) in the decision vector
        ``w = [x_0, u_0, x_1, u_1, ..., x_K]`` (the stage order HPIPM needs)."""
        xs = [k * (self.nx + self.nu) for k in range(self.K + 1)]
        us = [k * (self.nx + self.nu) + self.nx for k in range(self.K)]
        return xs, us

    def _build(self) -> None:
        cfg, W, n, K, dt = self.config, self.config.weights, self.n, self.K, self.dt
        nx, nu = self.nx, self.nu
        nw = (K + 1) * nx + K * nu
        w = ca.SX.sym("w", nw)
        # Parameters: target trajectory (K+1, 3) row-major, nominal posture (n,), base model.
        n_p = 3 * (K + 1) + n + 4
        p = ca.SX.sym("p", n_p)
        target = ca.reshape(p[0 : 3 * (K + 1)], 3, K + 1)
        q_nom = p[3 * (K + 1) : 3 * (K + 1) + n]
        k1, k2, k3, h_des = (p[3 * (K + 1) + n + i] for i in range(4))
        xs, us = self._offsets()
        X = [w[i : i + nx] for i in xs]
        U = [w[i : i + nu] for i in us]

        e1, e2, e3 = ca.exp(-k1 * dt), ca.exp(-k2 * dt), ca.exp(-k3 * dt)

        def f_discrete(x, u):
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
        sq = math.sqrt
        for k in range(K):
            g.append(f_discrete(X[k], U[k]) - X[k + 1])
            g.append(U[k][0] ** 2 + U[k][1] ** 2)  # |v_xy|^2 <= v_max^2 (stage-k path con.)
            res.append(sq(W.v_xy * dt) * U[k][0:2])
            res.append(sq(W.w_z * dt) * U[k][2])
            res.append(sq(W.alpha * dt) * U[k][NB_U:])
        for k in range(1, K + 1):
            x = X[k]
            ee = self.ee_world(x[0:NB], x[NB : NB + n])
            we = W.ee * dt + (W.ee_terminal if k == K else 0.0)
            wo = W.omega * dt + (W.omega_terminal if k == K else 0.0)
            res.append(sq(we) * (ee - target[:, k]))
            res.append(sq(W.q_dev * dt) * (x[NB : NB + n] - q_nom))
            res.append(sq(wo) * x[NB + n :])
        r = ca.vertcat(*res)
        gv = ca.vertcat(*g)
        ee_all = ca.horzcat(*[self.ee_world(x[0:NB], x[NB : NB + n]) for x in X])
        self._ee_plan = ca.Function("ee_plan", [w], [ee_all.T])  # (K+1, 3)
        f = 0.5 * ca.sumsqr(r)
        nlp = {"x": w, "p": p, "f": f, "g": gv}
        self._nw, self._np, self._ng = nw, n_p, gv.shape[0]

        common = {"print_time": False, "error_on_fail": False}
        if cfg.solver == "rti":
            Jr = ca.jacobian(r, w)
            lam_f = ca.SX.sym("lam_f")
            lam_g = ca.SX.sym("lam_g", self._ng)
            hess = ca.Function(
                "gn_hess",
                [w, p, lam_f, lam_g],
                [lam_f * (Jr.T @ Jr)],
                ["x", "p", "lam_f", "lam_g"],
                ["hess_gamma_x_x"],
            )
            opts = {
                **common,
                "hess_lag": hess,
                "qpsol": "hpipm",
                "max_iter": 1,
                "max_iter_ls": 0,
                "print_header": False,
                "print_iteration": False,
                "print_status": False,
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
                **common,
                "ipopt": {
                    "print_level": 0,
                    "sb": "yes",
                    "tol": 1e-8,
                    "max_iter": 200,
                    "warm_start_init_point": "yes",
                },
            }
            self.solver = ca.nlpsol("arm_mpc_ipopt", "ipopt", nlp, opts)

        # Constant bounds; x_0 and the base command box are overwritten per tick.
        inf = np.inf
        lbw, ubw = np.full(nw, -inf), np.full(nw, inf)
        th_lo = self.q_lower_mpc = (
            np.array(
                [C.ARM_JOINT_LIMITS[j][0] for j in self.desc.arm.joints]  # type: ignore[union-attr]
            )
            + cfg.limit_margin
        )
        th_hi = self.q_upper_mpc = (
            np.array(
                [C.ARM_JOINT_LIMITS[j][1] for j in self.desc.arm.joints]  # type: ignore[union-attr]
            )
            - cfg.limit_margin
        )
        for k in range(1, K + 1):
            i = xs[k]
            lbw[i + NB : i + NB + n], ubw[i + NB : i + NB + n] = th_lo, th_hi
            lbw[i + NB + n : i + nx], ubw[i + NB + n : i + nx] = -cfg.omega_max, cfg.omega_max
        for k in range(K):
            i = us[k]
            lbw[i + 2], ubw[i + 2] = -cfg.w_z_max, cfg.w_z_max
            lbw[i + NB_U : i + nu], ubw[i + NB_U : i + nu] = -cfg.alpha_max, cfg.alpha_max
        self._lbw, self._ubw = lbw, ubw
        lbg, ubg = np.zeros(self._ng), np.zeros(self._ng)
        for k in range(K):
            j = k * (nx + 1) + nx
            lbg[j], ubg[j] = -inf, cfg.v_max**2
        self._lbg, self._ubg = lbg, ubg
        self._xs, self._us = np.array(xs), np.array(us)

    # -- state ----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the previous plan (the next ``step`` starts from a resting guess)."""
        self._w_prev: np.ndarray | None = None
        self._t_prev: float | None = None
        self._last: MpcResult | None = None
        self._target_prev: np.ndarray | None = None

    @property
    def last_result(self) -> MpcResult | None:
        return self._last

    def set_nominal(self, q_nominal: np.ndarray) -> None:
        """Nominal posture of the joint-deviation cost (clamped into the joint limits)."""
        q = np.asarray(q_nominal, dtype=float).reshape(self.n)
        if np.all(np.isfinite(q)):
            self.q_nominal = np.clip(q, self.q_lower_mpc, self.q_upper_mpc)

    def warm_start(self, base_pose: np.ndarray, q: np.ndarray, q_goal: np.ndarray) -> None:
        """Seed the next solve with a rest-to-rest joint path from ``q`` to ``q_goal`` (e.g.
        the IK solution of the target, ``lab.control.ik``) over the horizon."""
        q, q_goal = np.asarray(q, dtype=float), np.asarray(q_goal, dtype=float)
        b = np.asarray(base_pose, dtype=float)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(q_goal)) and np.all(np.isfinite(b))):
            return
        q_goal = np.clip(q_goal, self.q_lower_mpc, self.q_upper_mpc)
        s = self.t_grid / self.t_grid[-1]
        blend = 10 * s**3 - 15 * s**4 + 6 * s**5  # minimum-jerk profile
        dblend = (30 * s**2 - 60 * s**3 + 30 * s**4) / self.t_grid[-1]
        ddblend = (60 * s - 180 * s**2 + 120 * s**3) / self.t_grid[-1] ** 2
        w = self._resting_guess(b, q)
        for k in range(self.K + 1):
            i = self._xs[k]
            w[i + NB : i + NB + self.n] = q + blend[k] * (q_goal - q)
            w[i + NB + self.n : i + self.nx] = dblend[k] * (q_goal - q)
        for k in range(self.K):
            i = self._us[k]
            w[i + NB_U : i + self.nu] = np.clip(
                ddblend[k] * (q_goal - q), -self.config.alpha_max, self.config.alpha_max
            )
        self._w_prev, self._t_prev = w, None

    def _resting_guess(self, base_pose: np.ndarray, q: np.ndarray) -> np.ndarray:
        w = np.zeros(self._nw)
        x = np.concatenate([base_pose, q, np.zeros(self.n)])
        for k in range(self.K + 1):
            w[self._xs[k] : self._xs[k] + self.nx] = x
        return w

    def _split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``w`` -> states X (K+1, nx) and inputs U (K, nu) (views of a padded copy)."""
        Z = np.concatenate([w, np.zeros(self.nu)]).reshape(self.K + 1, self.nx + self.nu)
        return Z[:, : self.nx], Z[: self.K, self.nx :]

    def _join(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        Z = np.concatenate([X, np.vstack([U, np.zeros((1, self.nu))])], axis=1)
        return Z.ravel()[: self._nw].copy()

    def _shifted(self, w: np.ndarray, shift_s: float) -> np.ndarray:
        """The plan ``w`` re-sampled ``shift_s`` later on the same grid: joint states from
        the exact piecewise-quadratic trajectory, base states linearly, inputs held; past
        the horizon the plan stays at its final state, at rest."""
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
        past = ts >= K * dt
        if np.any(past):
            Xn[past] = X[K]
            Xn[past, NB + n :] = 0.0
            Un[past[:K]] = 0.0
        Xn[:, NB : NB + n] = np.clip(Xn[:, NB : NB + n], self.q_lower_mpc, self.q_upper_mpc)
        return self._join(Xn, Un)

    # -- per tick -------------------------------------------------------------------------
    def step(
        self,
        base_pose: np.ndarray,
        q: np.ndarray,
        qd: np.ndarray,
        target_w: np.ndarray,
        t: float | None = None,
    ) -> MpcResult:
        """One MPC tick (see the class doc). ``t`` is the absolute time (s); when None it
        advances by one node from the previous tick."""
        t0 = time.perf_counter()
        try:
            return self._step(base_pose, q, qd, target_w, t, t0)
        except Exception as e:  # never raise into the control loop
            return self._fallback(t, t0, MpcStatus.FALLBACK, f"internal error: {e!r}")

    def _time(self, t: float | None) -> float:
        if t is not None and math.isfinite(float(t)):
            return float(t)
        return (self._t_prev + self.dt) if self._t_prev is not None else 0.0

    def _step(self, base_pose, q, qd, target_w, t, t_start) -> MpcResult:
        cfg, n, K = self.config, self.n, self.K
        t_now = self._time(t)
        b = np.asarray(base_pose, dtype=float).reshape(NB)
        q = np.asarray(q, dtype=float).reshape(n)
        qd = np.asarray(qd, dtype=float).reshape(n)
        if not (np.all(np.isfinite(b)) and np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            return self._fallback(t_now, t_start, MpcStatus.INVALID_STATE, "non-finite state")
        b = b.copy()
        notes = []
        # Unwrap the measured yaw next to the previous plan's, so the warm start stays close.
        if self._w_prev is not None:
            yaw_prev = self._w_prev[5]
            b[5] = yaw_prev + math.remainder(b[5] - yaw_prev, 2.0 * math.pi)
        # Clamp the measured joint state into the constraint set (keeps the QP feasible).
        q_c = np.clip(q, self.q_lower_mpc, self.q_upper_mpc)
        qd_c = np.clip(qd, -cfg.omega_max, cfg.omega_max)
        state_clamped = bool(np.any(q_c != q) or np.any(qd_c != qd))
        if state_clamped:
            notes.append("state clamped into the limits")
        target, target_err, adjusted = self._prepare_target(b, q_c, target_w)
        if adjusted:
            notes.append(f"target adjusted by {target_err:.3f} m")

        # Initial guess: previous plan shifted by the elapsed time.
        if self._w_prev is None:
            w0 = self._resting_guess(b, q_c)
        elif self._t_prev is None:
            w0 = self._w_prev
        else:
            w0 = self._shifted(self._w_prev, t_now - self._t_prev)
        x0 = np.concatenate([b, q_c, qd_c])
        w0 = w0.copy()
        w0[0 : self.nx] = x0
        lbw, ubw = self._lbw.copy(), self._ubw.copy()
        lbw[0 : self.nx] = ubw[0 : self.nx] = x0
        vmax = cfg.v_max if cfg.mobile_base else 0.0
        wmax = cfg.w_z_max if cfg.mobile_base else 0.0
        for i in self._us:
            lbw[i : i + 2], ubw[i : i + 2] = -vmax, vmax
            lbw[i + 2], ubw[i + 2] = -wmax, wmax
        w0 = np.clip(w0, lbw, ubw)
        # CasADi reshapes column-major, so the row-major (K+1, 3) target gives columns p_ref,k.
        pvec = np.concatenate([target.ravel(), self.q_nominal, self.base_params.as_array()])
        try:
            sol = self.solver(x0=w0, p=pvec, lbx=lbw, ubx=ubw, lbg=self._lbg, ubg=self._ubg)
            w = np.asarray(sol["x"]).ravel()
        except Exception as e:  # noqa: BLE001 - CasADi raises RuntimeError subclasses
            return self._fallback(t_now, t_start, MpcStatus.FALLBACK, f"solver raised: {e}")
        tol = 1e-3
        bad = not np.all(np.isfinite(w))
        if not bad:
            bad = bool(np.any(w < lbw - tol) or np.any(w > ubw + tol))
        if bad:
            return self._fallback(t_now, t_start, MpcStatus.FALLBACK, "solve not finite/feasible")
        w = np.clip(w, lbw, ubw)
        self._w_prev, self._t_prev = w, t_now
        self._target_prev = target
        status = MpcStatus.OK
        if adjusted:
            status = MpcStatus.TARGET_ADJUSTED
        if state_clamped:
            status = MpcStatus.STATE_CLAMPED
        res = self._result(w, t_now, target, target_err, t_start, status, "; ".join(notes))
        self._last = res
        return res

    def _prepare_target(
        self, b: np.ndarray, q: np.ndarray, target_w: Any
    ) -> tuple[np.ndarray, float, bool]:
        """(K+1, 3) world target: non-finite rows replaced, clamped into the workspace
        (around the *current* base). Returns it, the distance asked -> used at k = 0, and
        whether anything changed."""
        K = self.K
        try:
            tg = np.array(target_w, dtype=float)
            if tg.shape == (3,):
                tg = np.tile(tg, (K + 1, 1))
            if tg.shape != (K + 1, 3):
                raise ValueError(f"target shape {tg.shape}; expected (3,) or ({K + 1}, 3)")
        except (ValueError, TypeError):
            tg = np.full((K + 1, 3), np.nan)
        asked0 = tg[0].copy()
        finite = np.all(np.isfinite(tg), axis=1)
        adjusted = not bool(np.all(finite))
        if not np.all(finite):
            if self._target_prev is not None:
                fill = self._target_prev
            else:
                ee = np.asarray(self.ee_world(b, q)).ravel()
                fill = np.tile(ee, (K + 1, 1))
            tg[~finite] = fill[~finite]
        # Clamp in the current base frame.
        R = _rpy_np(b[3:6])
        p_b = (tg - b[0:3]) @ R
        extra = self.config.v_max * self.config.horizon_s if self.config.mobile_base else 0.0
        p_b_c = self.workspace.clamp_base(p_b, extra)
        out = b[0:3] + p_b_c @ R.T
        moved = np.linalg.norm(out - tg, axis=1)
        adjusted = adjusted or bool(np.any(moved > 1e-9))
        err = float(np.linalg.norm(out[0] - asked0)) if np.all(np.isfinite(asked0)) else math.inf
        return out, err, adjusted

    def _result(self, w, t_now, target, target_err, t_start, status, message) -> MpcResult:
        n, nx, nu = self.n, self.nx, self.nu
        X, U = self._split(w)
        cmd = U[0, 0:NB_U].copy()
        speed = math.hypot(cmd[0], cmd[1])
        if speed > self.config.v_max:
            cmd[0:2] *= self.config.v_max / speed
        cmd[2] = float(np.clip(cmd[2], -self.config.w_z_max, self.config.w_z_max))
        ee = np.asarray(self._ee_plan(w))
        return MpcResult(
            t0=t_now,
            t=self.t_grid.copy(),
            q=X[:, NB : NB + n].copy(),
            qd=X[:, NB + n :].copy(),
            qdd=U[:, NB_U:].copy(),
            base_pose=X[:, 0:NB].copy(),
            base_cmd=cmd,
            ee_w=ee,
            target_w=target.copy(),
            target_error_m=target_err if math.isfinite(target_err) else 0.0,
            solve_time_s=time.perf_counter() - t_start,
            status=status,
            message=message,
        )

    def _ee_np(self, base_pose: np.ndarray, q: np.ndarray) -> np.ndarray:
        p_b = np.asarray(self._fk(q)[0]).ravel()
        return base_pose[0:3] + _rpy_np(base_pose[3:6]) @ p_b

    def _fallback(self, t: float | None, t_start: float, status: MpcStatus, msg: str) -> MpcResult:
        """Previous plan shifted to ``t`` (or a resting hold at the nominal posture)."""
        t_now = self._time(t)
        if self._w_prev is not None:
            shift = t_now - self._t_prev if self._t_prev is not None else 0.0
            w = self._shifted(self._w_prev, shift)
            # The shifted plan starts where the old plan predicted we would be.
        else:
            last_q = self._last.q[0] if self._last is not None else self.q_nominal
            w = self._resting_guess(np.array([0, 0, self.base_params.h_des, 0, 0, 0.0]), last_q)
        for i in self._us:  # no base motion on a fallback plan
            w[i : i + NB_U] = 0.0
        self._w_prev, self._t_prev = w, t_now
        target = (
            self._target_prev if self._target_prev is not None else np.asarray(self._ee_plan(w))
        )
        res = self._result(w, t_now, target, 0.0, t_start, status, msg)
        self._last = res
        return res

    # -- convenience ----------------------------------------------------------------------
    def time_grid(self, t: float) -> np.ndarray:
        """Absolute times (K+1,) at which ``step`` expects the target trajectory."""
        return t + self.t_grid

    def with_config(self, **changes: Any) -> ArmMpc:
        """A new MPC (new solver build) with some ``MpcConfig`` fields changed."""
        return ArmMpc(self.desc, replace(self.config, **changes), self.base_params)
