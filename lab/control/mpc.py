"""Floating-base arm MPC of paper Sec. III-B (eq. 2-3), solved by real-time iteration.

Model (paper eq. 2-3, with the base's horizontal motion as the policy follows its
command), for an arm of ``n`` joints on ALMA's base::

    x = [p_x, p_y, p_z, r_x, r_y, r_z, v_x, v_y, w_z, c_x, c_y, c_wz,
         theta_1..n, omega_1..n]                                     (12 + 2n,)
    u = [c_x', c_y', c_wz', alpha_1..n (, s)]                        (3 + n (+ 1),)

    (p_x, p_y)' = R_z(r_z) (v_x, v_y)      p_z' = -kappa_1 (p_z - h_des)
    r_x' = -kappa_2 r_x     r_y' = -kappa_3 r_y     r_z' = w_z
    (v_x, v_y)' = kappa_v ((c_x, c_y) - (v_x, v_y))    w_z' = kappa_w (c_wz - w_z)
    c' = u_c                theta' = omega          omega' = alpha

The base command ``c`` sent to the locomotion policy is a state and its rate the input:
the command is continuous from tick to tick (``MpcResult.base_cmd_at``), its rate is
bounded and penalised, and the plan knows that the base reaches a new command only after
the policy's lag (``kappa_v``, ``kappa_w``, fitted to the policy by
``lab.eval.fit_base_model`` like kappa_1..3). With the command as an input and the base
following it at once, the RTI flipped the command between its bounds whenever the target
moved; a walking robot cannot follow that.

Frames: ``p`` is the base origin (geometric centre of the trunk) in the world frame;
``(r_x, r_y, r_z)`` = roll, pitch, yaw with ``R_world_base = Rz Ry Rx``
(``lab.robot.casadi_kinematics.rpy_matrix``). The base velocity ``(v_x, v_y)`` and command
``(c_x, c_y)`` are expressed in the base *heading* frame (the world frame turned by the yaw
only), the frame in which the locomotion policy reads its command; with roll and pitch
near zero it is the base frame. ``w_z``, ``c_wz`` are yaw rates. The paper writes
``p_xy' = v_xy`` without naming the frame; the heading frame is our choice because it is
what the policy tracks.

Discretisation: ``K = nodes`` intervals of ``dt = horizon_s / K`` (default 1 s, 20 nodes),
exact for piecewise-constant inputs except the planar rotation (mid-interval heading);
``_lagged_command_step`` gives ``c+``, ``v+`` and the interval's displacement ``D``
(integral of the velocity) in closed form::

    p_xy+ = p_xy + R_z(r_z + D_wz / 2) D_xy,   r_z+ = r_z + D_wz,   c+ = c + dt u_c
    p_z+  = h_des + (p_z - h_des) exp(-kappa_1 dt),   r_x+ = r_x exp(-kappa_2 dt), ...
    theta+ = theta + dt omega + dt^2 alpha / 2,        omega+ = omega + dt alpha

Cost (a sum of squares, so Gauss-Newton applies); ``p_ee(x)`` is the end-effector position
in the world frame (``lab.robot.casadi_kinematics.ee_world_function``) and ``p_ref,k`` the
caller's target trajectory sampled on the MPC's time grid (a preview of the moving target;
without it a moving target is tracked ~10x worse)::

    J = sum_{k=1}^{K} dt [ w_ee |p_ee(x_k) - p_ref,k|^2 + w_q |theta_k - theta_nom|^2
                           + w_omega |omega_k|^2 + w_v |c_xy,k|^2 + w_wz c_wz,k^2 ]
      + sum_{k=0}^{K-1} dt [ w_dv |c_xy,k'|^2 + w_dw c_wz,k'^2 + w_alpha |alpha_k|^2 ]
      + w_ee_terminal |p_ee(x_K) - p_ref,K|^2 + w_omega_terminal |omega_K|^2
      + sum_{k=0}^{K-1} dt [ rho s_k + s_k^2 ]                 (with the torque bound)

Constraints: ``x_0`` fixed to the measured state (``lbx = ubx``, so no limits on ``x_0``);
for ``k >= 1`` the joint position limits (shrunk by ``limit_margin``),
``|omega| <= omega_max``, ``|c_wz| <= w_z_max``, ``|c_x|, |c_y| <= v_max`` and
``c_x^2 + c_y^2 <= v_max^2`` (the policy's command range; imposed on
``c_k+1 = c_k + dt u_c,k`` as a stage constraint); ``|alpha| <= alpha_max``,
``|c_x'|, |c_y'| <= cmd_acc_max``, ``|c_wz'| <= cmd_yaw_acc_max``. The initial velocity is
the measured twist (``step(base_twist=...)``) or the previous plan's; the initial command
is the previous plan's at the tick's time, or the caller's (a manual command in force).

Torque bound (``MpcConfig.torque_limit``, on by default): at every interval start
``k = 0..K-1`` and for each bounded joint ``j``::

    |tau_j(r_x,k, r_y,k, theta_k, omega_k, alpha_k)| <= tau_max_j + s_k,    s_k >= 0

with ``tau`` the arm's inverse dynamics, base fixed and gravity rotated by roll and pitch
(``arm_inverse_dynamics_function``, a CasADi RNEA equal to ``pinocchio.rnea``; the wrench
prediction's model), ``tau_max = torque_margin * effort`` (0.95 x 40 = 38 Nm: the heavy
arm's holding torque reaches 36.4 Nm stretched out horizontally, and the controller keeps
2 Nm for its feedback before the drives saturate). The slack ``s_k`` (the last input) with
the exact L1 penalty ``rho = torque_penalty`` keeps the QP feasible from any measured
state; it is zero whenever the bound can be met. ``x_0`` is fixed, so the first interval's
torque is linear in ``alpha_0`` and the QP meets it exactly: the executed torques respect
the bound (``python -m lab.bench.mpc``, heavy arm, random target jumps: at most 38.0 Nm
over the first intervals against 94-109 Nm without the bound; in MuJoCo the controller's
largest request 38.7 Nm against 99-490 Nm before clipping). Later nodes are linearised
once a tick, so right after a jump, and near postures whose holding torque is at the
bound, they can exceed it by several Nm for some ticks. Bounded joints: those whose torque
over sampled extreme states reaches half the bound (FA_ROT, < 2 Nm, never is; the light
arm bounds only SH_FLE).

Solver (compared with converged IPOPT by ``python -m
lab.bench.mpc``): real-time iteration, one Gauss-Newton SQP step per control tick,
warm-started from the previous plan shifted by the elapsed time. Per tick one CasADi MX
Function, evaluated through a ``FunctionBuffer`` on preallocated numpy arrays (converting
arrays to DMs and back cost ~0.1 ms a tick), does everything (``_RtiSolver``): shift the
previous plan, build the QP at it (SX: Gauss-Newton Hessian ``J_r^T J_r``, gradient
``J_r^T r``, constraint Jacobian; the torque rows' RNEA and its Jacobian per node from a
small function compiled to C, ``compile_torque``), solve it with HPIPM (stage structure
``[x_0, u_0, x_1, ...]``, ``g = [gap_0, con_0, gap_1, ...]``; ``mode='speed_abs'``,
``mu0 = qp_mu0``, exit at complementarity ``qp_tol``, at most ``qp_iter_max`` iterations,
which bounds the ticks after a target jump) and add the step. The QP's variables leave out
what no input moves: the base height, roll and pitch follow from ``x_0`` in closed form,
and with a welded base (``mobile_base`` False) the whole base pose is constant and there
is no base command; so two QP variants are built (mobile or not), ``mobile_base`` picks
one per tick. The plan keeps the full layout above. Everything is built once per arm
configuration; a tick changes only numbers (guess, parameters).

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
import hashlib
import json
import math
import os
import shutil
import subprocess
import tempfile
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from functools import cached_property
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from lab.robot import constants as C
from lab.robot.casadi_kinematics import (
    _axis_of,
    arm_fk_function,
    axis_angle_matrix,
    ee_world_function,
    rpy_matrix,
)
from lab.robot.description import Body, RobotDescription
from lab.robot.pinocchio_model import build_pinocchio
from lab.robot.spatial import rpy_to_matrix

BASE_MODEL_PATH = Path(__file__).resolve().parents[2] / "policies" / "base_model.json"
NB = 6  # base pose block [p_x, p_y, p_z, r_x, r_y, r_z]
I_V = 6  # base velocity block [v_x, v_y, w_z] (heading frame), states I_V..I_V+3
I_C = 9  # base command block [c_x, c_y, c_wz] (heading frame), states I_C..I_C+3
NXB = 12  # base states: pose, velocity, command; the joints follow
NB_U = 3  # base command-rate inputs [c_x', c_y', c_wz']
_CC_FLAGS = "-O2 -fPIC -shared"
_SLACK_QUADRATIC = 1.0  # 1/(Nm^2 s): quadratic weight on the torque slack (strict convexity)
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
    ``kappa_2``, ``kappa_3`` (1/s): decay rates of roll and pitch towards zero;
    ``kappa_v``, ``kappa_w`` (1/s): rates at which the base's horizontal velocity and yaw
    rate follow the command, ``v' = kappa_v (c_xy - v)``, ``w_z' = kappa_w (c_wz - w_z)``.
    """

    kappa_1: float = 5.0
    kappa_2: float = 5.0
    kappa_3: float = 5.0
    h_des: float = 0.5
    kappa_v: float = 4.0
    kappa_w: float = 4.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"BaseModelParams.{f.name} must be a finite number, got {v!r}")
        for name in ("kappa_1", "kappa_2", "kappa_3", "kappa_v", "kappa_w"):
            if not 0.0 < getattr(self, name) <= 1000.0:
                raise ValueError(
                    f"BaseModelParams.{name} must be in (0, 1000] 1/s, got {getattr(self, name)}"
                )
        if not 0.1 <= self.h_des <= 1.5:
            raise ValueError(f"BaseModelParams.h_des must be in [0.1, 1.5] m, got {self.h_des}")

    def as_array(self) -> np.ndarray:
        """(6,) = [kappa_1, kappa_2, kappa_3, h_des, kappa_v, kappa_w]."""
        return np.array(
            [self.kappa_1, self.kappa_2, self.kappa_3, self.h_des, self.kappa_v, self.kappa_w]
        )

    @staticmethod
    def from_dict(d: dict[str, Any]) -> BaseModelParams:
        """Read ``{"kappa": [k1, k2, k3], "h_des": h, "kappa_v": kv, "kappa_w": kw}`` (what
        ``lab.eval.fit_base_model`` writes) or ``kappa_1``, ``kappa_2``, ``kappa_3``
        separately; missing keys keep their defaults. ``source``, ``date``,
        ``notes`` and keys starting with ``_`` are documentation. Raises ValueError for
        anything else, listing the allowed keys."""
        allowed = ["h_des", "kappa", "kappa_1", "kappa_2", "kappa_3", "kappa_v", "kappa_w"]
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
    cmd_rate_xy: float = 80.0  # 1/((m/s^2)^2 s): the command's rate, c_xy'
    cmd_rate_wz: float = 40.0  # 1/((rad/s^2)^2 s): c_wz'


@dataclass(frozen=True)
class MpcConfig:
    """Horizon, bounds and solver. ``mobile_base`` is the default of ``ArmMpc.mobile_base``
    (False pins the base command to zero: a welded or standing base; both QP variants are
    built, the flag picks one per tick). ``solver``: ``"rti"`` (the real-time scheme) or
    ``"ipopt"`` (the same NLP solved to convergence, for comparisons). ``torque_limit``,
    ``torque_margin``, ``torque_penalty``: the torque bound of the module docstring;
    ``compile_torque``: compile its rows to C (falls back to CasADi's virtual machine
    without a compiler); ``qp_*``: HPIPM's options."""

    horizon_s: float = 1.0
    nodes: int = 20
    weights: MpcWeights = field(default_factory=MpcWeights)
    v_max: float = 0.5  # m/s, |v_xy| (paper Sec. IV: commands up to 0.5 m/s)
    w_z_max: float = 0.5  # rad/s
    cmd_acc_max: float = 0.8  # m/s^2, |c_x'|, |c_y'|
    cmd_yaw_acc_max: float = 1.5  # rad/s^2, |c_wz'|
    omega_max: float = C.ARM_VELOCITY_RAD_S
    alpha_max: float = C.ARM_ACCELERATION_RAD_S2
    limit_margin: float = 0.05  # rad inside the joint ranges
    ground_clearance: float = 0.05  # m above the ground estimate p_z - h_des (flat ground)
    mobile_base: bool = True
    solver: str = "rti"
    qp_iter_max: int = 12  # HPIPM interior-point iterations per QP (bounds the tail)
    qp_mu0: float = 100.0  # HPIPM initial barrier parameter
    qp_tol: float = 1e-6  # HPIPM exit tolerance on the complementarity (mode speed_abs)
    torque_limit: bool = True  # bound the planned inverse-dynamics torques (module doc)
    torque_margin: float = 0.95  # fraction of each arm drive's effort limit the plan may use
    torque_penalty: float = 1e4  # 1/(Nm s): L1 weight of the torque-bound slack
    compile_torque: bool = True  # compile the torque rows' RNEA + Jacobian to C (cached)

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
        bounds = ("v_max", "w_z_max", "cmd_acc_max", "cmd_yaw_acc_max", "omega_max", "alpha_max")
        for name in bounds:
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.limit_margin < 0.5:
            raise ValueError(f"limit_margin must be in [0, 0.5) rad, got {self.limit_margin}")
        if not 0.0 < self.torque_margin <= 1.0:
            raise ValueError(f"torque_margin must be in (0, 1], got {self.torque_margin}")
        if not self.torque_penalty > 0.0:
            raise ValueError(f"torque_penalty must be > 0, got {self.torque_penalty}")
        if not 1 <= self.qp_iter_max <= 1000:
            raise ValueError(f"qp_iter_max must be in [1, 1000], got {self.qp_iter_max}")
        for name in ("qp_mu0", "qp_tol"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")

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
    ``base_cmd`` (3,) = ``(v_x, v_y, w_z)`` for the locomotion policy at ``t0`` (heading
    frame, m/s and rad/s; ``base_cmd_at`` gives it at later times); ``base_vel`` (K+1, 3)
    the base velocity the plan expects, ``base_cmd_plan`` (K+1, 3) the planned command
    and ``base_cmd_rate`` (K, 3) its rate, held over each interval; ``solve_time_s`` the
    whole tick (solver and bookkeeping, wall clock) and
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
    base_vel: np.ndarray
    base_cmd_plan: np.ndarray
    base_cmd_rate: np.ndarray
    target_w: np.ndarray
    target_error_m: float
    solve_time_s: float
    cpu_time_s: float
    status: MpcStatus
    message: str = ""
    ee_fn: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = field(
        default=None, repr=False, compare=False
    )
    tau_fn: Callable[[MpcResult], np.ndarray] | None = field(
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

    @cached_property
    def tau(self) -> np.ndarray:
        """(K, n) planned joint torques (Nm): the arm's inverse dynamics (base fixed,
        gravity from the planned roll and pitch) at the start of each interval,
        ``RNEA(q_k, qd_k, qdd_k)``; computed on first access. With the torque bound on,
        ``|tau[0]| <= MpcConfig.torque_margin * effort`` for the bounded joints."""
        if self.tau_fn is None:
            return np.full(self.qdd.shape, np.nan)
        return self.tau_fn(self)

    def base_cmd_at(self, t_abs: float) -> np.ndarray:
        """The planned base command (3,) at absolute time ``t_abs``:
        ``c(t_k + s) = c_k + s c'_k``, continuous in time. Times are clamped to
        ``[t0, t0 + horizon]``; a non-finite time reads ``t0``."""
        dt = float(self.t[1] - self.t[0])
        K = self.base_cmd_rate.shape[0]
        ts = float(t_abs) - self.t0
        ts = min(max(ts if math.isfinite(ts) else 0.0, 0.0), float(self.t[-1]))
        k = min(int(ts / dt), K - 1)
        return self.base_cmd_plan[k] + (ts - k * dt) * self.base_cmd_rate[k]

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
def _lagged_command_step(vel: Any, cmd: Any, rate: Any, kappa: Any, dt: float) -> tuple:
    """One interval of the base's command-following model, exact for a constant command
    rate ``r`` (per component, ``c' = r``, ``v' = kappa (c - v)``)::

        c+ = c + dt r
        v+ = c+ - r / kappa + (v - c + r / kappa) exp(-kappa dt)
        D  = int_0^dt v = c dt + r dt^2 / 2 - r dt / kappa
                          + (v - c + r / kappa) (1 - exp(-kappa dt)) / kappa

    Returns ``(c+, v+, D)`` (CasADi expressions or numpy arrays, like the inputs)."""
    exp = ca.exp if isinstance(kappa, (ca.SX, ca.MX)) else np.exp
    E = exp(-kappa * dt)
    lead = rate / kappa
    e = vel - cmd + lead
    c_next = cmd + dt * rate
    v_next = c_next - lead + e * E
    moved = cmd * dt + 0.5 * rate * dt * dt - lead * dt + e * (1.0 - E) / kappa
    return c_next, v_next, moved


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


def arm_inverse_dynamics_function(
    desc: RobotDescription, model: pin.Model | None = None
) -> ca.Function:
    """``arm_rnea(roll_pitch (2,), q, qd, qdd (n,)) -> tau (n,)``: the arm's joint torques
    (Nm) by the recursive Newton-Euler algorithm in CasADi, with the base fixed (base
    velocity and acceleration ignored, as in the wrench prediction) and gravity rotated into
    the base frame by the base roll and pitch (``R_world_base = Rz Ry Rx``; yaw does not
    change it). Built from the Pinocchio model's joint placements, link inertias and
    armature, so it equals ``pinocchio.rnea`` of the full model at zero base velocity and
    acceleration (a test checks it to 1e-9).

    Spatial vectors are ``(linear, angular)`` in each joint's frame, about its origin; a
    joint ``i`` with placement ``(R_i, p_i)`` in its parent's frame and revolute axis
    ``a_i``::

        forward:  w_i = R^T w_p + a qd_i,          v_i = R^T (v_p + w_p x p)
                  dw_i = R^T dw_p + a qdd_i + w_i x a qd_i
                  dv_i = R^T (dv_p + dw_p x p) + v_i x a qd_i       (dv_0 = -g_base)
        body:     (f_i, n_i) = I_i (dv_i, dw_i) + (v_i, w_i) x* I_i (v_i, w_i)
        backward: tau_i = a . n_i + armature_i qdd_i,
                  f_p += R f_i,   n_p += R n_i + p x R f_i
    """
    arm = desc.arm
    if arm is None:
        raise ValueError("arm configuration 'none' has no arm; choose one with an arm")
    pm: pin.Model = model if model is not None else build_pinocchio(desc)
    ids = [pm.getJointId(j) for j in arm.joints]
    n = len(ids)
    pos = {jid: i for i, jid in enumerate(ids)}
    if pm.parents[ids[0]] != 1 or any(pm.parents[j] not in pos for j in ids[1:]):
        raise RuntimeError(f"arm joints {arm.joints} are not a subtree on the base")
    rp, q, qd, qdd = (ca.SX.sym(nm, k) for nm, k in (("rp", 2), ("q", n), ("qd", n), ("qdd", n)))
    g = float(np.linalg.norm(pm.gravity.linear))
    g_b = rpy_matrix(ca.vertcat(rp[0], rp[1], 0.0)).T @ ca.DM([0.0, 0.0, -g])
    zero = ca.DM.zeros(3)
    R_of: dict[int, Any] = {}
    p_of: dict[int, Any] = {}
    vel: dict[int, tuple[Any, Any]] = {}
    acc: dict[int, tuple[Any, Any]] = {}
    for i, jid in enumerate(ids):
        M = pm.jointPlacements[jid]
        a = ca.DM(_axis_of(pm.joints[jid]))
        R = ca.DM(M.rotation) @ axis_angle_matrix(_axis_of(pm.joints[jid]), q[i])
        p = ca.DM(M.translation)
        parent = pm.parents[jid]
        vp, wp = vel[parent] if parent in pos else (zero, zero)
        dvp, dwp = acc[parent] if parent in pos else (-g_b, zero)
        w = R.T @ wp + a * qd[i]
        v = R.T @ (vp + ca.cross(wp, p))
        acc[jid] = (
            R.T @ (dvp + ca.cross(dwp, p)) + ca.cross(v, a * qd[i]),
            R.T @ dwp + a * qdd[i] + ca.cross(w, a * qd[i]),
        )
        vel[jid] = (v, w)
        R_of[jid], p_of[jid] = R, p
    force: dict[int, tuple[Any, Any]] = {}
    for jid in ids:
        inertia = pm.inertias[jid]
        m, c = float(inertia.mass), ca.DM(inertia.lever)
        I_o = ca.DM(inertia.inertia) - m * ca.skew(c) @ ca.skew(c)  # about the joint origin

        def times_inertia(lin: Any, ang: Any, m: float = m, c: Any = c, I_o: Any = I_o) -> Any:
            return m * (lin - ca.cross(c, ang)), m * ca.cross(c, lin) + I_o @ ang

        v, w = vel[jid]
        h_lin, h_ang = times_inertia(v, w)
        f_lin, f_ang = times_inertia(*acc[jid])
        force[jid] = (
            f_lin + ca.cross(w, h_lin),
            f_ang + ca.cross(w, h_ang) + ca.cross(v, h_lin),
        )
    tau: list[Any] = [None] * n
    for i in reversed(range(n)):
        jid = ids[i]
        f_lin, f_ang = force[jid]
        a = ca.DM(_axis_of(pm.joints[jid]))
        tau[i] = ca.dot(a, f_ang) + float(pm.armature[pm.idx_vs[jid]]) * qdd[i]
        parent = pm.parents[jid]
        if parent in pos:
            R, p = R_of[jid], p_of[jid]
            f_p = R @ f_lin
            pl, pa = force[parent]
            force[parent] = (pl + f_p, pa + R @ f_ang + ca.cross(p, f_p))
    return ca.Function(
        "arm_rnea", [rp, q, qd, qdd], [ca.vertcat(*tau)], ["roll_pitch", "q", "qd", "qdd"], ["tau"]
    )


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
        r = np.sqrt(np.einsum("ij,ij->i", d, d))
        scale = np.clip(r, self.r_min, self.r_max + extra_reach) / np.maximum(r, 1e-9)
        out = self.shoulder_b + d * scale[:, None]
        tiny = r < 1e-9
        if tiny.any():  # at the pivot: straight up
            out[tiny] = self.shoulder_b + np.array([0.0, 0.0, self.r_min])
        inside = np.all((out > self.box_lo) & (out < self.box_hi), axis=1)
        if np.any(inside):
            out[inside, 2] = self.box_hi[2]
        return out


@dataclass(frozen=True)
class _Ocp:
    """One OCP transcription in the solver's variables ``z`` (stage-major ``[x_0, u_0, x_1,
    ...]``, HPIPM's layout): residuals ``r`` (cost ``|r|^2 / 2 + lin . z``), constraints
    ``lbg <= g <= ubg`` (per stage: gap, then the stage constraints), bounds, the plan in
    the full layout ``w_full(z, p)``, and ``sel``: the full-layout index of each entry of
    ``z`` (``w_full[sel] = z``)."""

    z: Any
    p: Any
    r: Any
    g: Any
    jac_g: Any  # dg/dz, with the torque rows' derivatives computed once for both bounds
    lbg: np.ndarray
    ubg: np.ndarray
    lbz: np.ndarray
    ubz: np.ndarray
    lin: np.ndarray
    w_full: Any
    sel: np.ndarray
    x0_q: Any  # x_0 in the solver's variables, from p
    nxq: int  # states per stage
    nuq: int  # inputs per stage
    ncon: list[int]  # stage constraints of each stage
    torque_in: tuple[Any, Any] | None = None  # symbols (tau (nt, K), dtau/d(q, qd, qdd))
    torque_args: list[Any] | None = None  # (roll/pitch, q, qd, qdd) per node, (., K) each


def _jit_cache() -> Path:
    """Where compiled functions are kept: ``$XDG_CACHE_HOME/alma_lab/casadi`` (default
    ``~/.cache/...``), a directory of the user's own (not a shared temporary one, whose
    libraries another user could plant)."""
    root = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(root) / "alma_lab" / "casadi"


def _compiled(fn: ca.Function) -> ca.Function | None:
    """``fn`` compiled to C with the system compiler (``cc -O2``) and loaded back, cached
    by a hash of the generated code (``_jit_cache``; a compile takes ~0.5 s, a cache hit
    ~ms). None when no compiler is found or anything fails: the caller keeps CasADi's
    virtual machine."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None
    try:
        gen = ca.CodeGenerator(fn.name() + ".c", {"with_header": False})
        gen.add(fn)
        code = gen.dump()
        key = hashlib.sha256((code + _CC_FLAGS).encode()).hexdigest()[:20]
        cache = _jit_cache()
        lib = cache / f"{fn.name()}_{key}.so"
        if not lib.exists():
            cache.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=cache) as tmp:
                src = Path(tmp) / f"{fn.name()}.c"
                src.write_text(code)
                out = Path(tmp) / lib.name
                cmd = [cc, *_CC_FLAGS.split(), "-o", str(out), str(src)]
                subprocess.run(cmd, check=True, capture_output=True, timeout=120)
                os.replace(out, lib)  # atomic: concurrent builders agree
        compiled = ca.external(fn.name(), str(lib))
        if compiled.n_in() != fn.n_in() or compiled.n_out() != fn.n_out():
            return None
        return compiled
    except (OSError, RuntimeError, subprocess.SubprocessError):
        return None


def _bind(fn: ca.Function, args: list[np.ndarray]) -> tuple[Any, Callable[[], Any], list]:
    """A ``FunctionBuffer`` of ``fn`` reading ``args`` and writing into new arrays, so a
    call converts nothing (``Function.call`` spends ~0.1 us an element converting numpy
    arrays to and from DMs, ~0.1 ms a tick here). Returns the buffer, its evaluation and
    ``[*args, *outputs]`` (keep them alive with the buffer)."""
    buf, run = fn.buffer()
    outs = [np.zeros(max(1, fn.nnz_out(i))) for i in range(fn.n_out())]
    set_arg: Any = buf.set_arg  # the SWIG signature is (i, buffer); its stub adds a size
    set_res: Any = buf.set_res
    for i, a in enumerate(args):
        set_arg(i, a.data)
    for i, a in enumerate(outs):
        set_res(i, a.data)
    return buf, run, [*args, *outs]


@dataclass(frozen=True)
class _RtiParts:
    """One RTI variant: ``z_lin(w_prev, shift_s, p)`` the shifted guess in the solver's
    variables (``x_0`` the measured state); ``tau_args(z, p)`` the torque function's
    inputs (None without a torque bound); ``qp(z, p[, tau, dtau]) -> (H, g, A, lba, uba,
    lbx, ubx, w)`` the Gauss-Newton QP and the guess in the full layout; ``conic`` HPIPM;
    ``sel`` the full-layout index of each solver variable."""

    z_lin: ca.Function
    tau_args: ca.Function | None
    qp: ca.Function
    conic: ca.Function
    sel: np.ndarray


class _RtiSolver:
    """One real-time iteration: ``call(w_prev, shift_s, p, mobile) -> w`` (numpy, the full
    layout) shifts the previous plan by ``shift_s`` (in ``[0, dt)``), linearises there
    (``x_0`` set to the measured state), solves the QP with HPIPM and applies the step:
    one MX Function per variant, evaluated through a ``FunctionBuffer`` on preallocated
    arrays.

    CasADi 3.8 pitfalls met here: HPIPM segfaults when one of its inputs or outputs is
    left unconnected (inside an MX Function or a buffer), so all are wired; and a buffer
    on the conic itself carried state from one solve to the next (wrong steps after a
    target jump), while the buffered MX Function matches ``conic.call`` (tested)."""

    def __init__(
        self, variants: dict[bool, _RtiParts], tau_map: ca.Function | None, nw: int, n_p: int
    ) -> None:
        self.w_prev = np.zeros(nw)
        self.shift = np.zeros(1)
        self.p = np.zeros(n_p)
        self.functions: dict[bool, ca.Function] = {}
        self._run: dict[bool, tuple[Callable[[], Any], np.ndarray]] = {}
        self._keep: list[Any] = []
        for mobile, v in variants.items():
            wp, sh, pp = ca.MX.sym("w_prev", nw), ca.MX.sym("shift_s"), ca.MX.sym("p", n_p)
            z = v.z_lin(wp, sh, pp)
            torque: list[Any] = []
            if v.tau_args is not None and tau_map is not None:
                torque = tau_map.call(v.tau_args.call([z, pp]))
            qp = v.qp.call([z, pp, *torque])
            nz = v.conic.nnz_in(7)
            sol = v.conic(
                h=qp[0],
                g=qp[1],
                a=qp[2],
                lba=qp[3],
                uba=qp[4],
                lbx=qp[5],
                ubx=qp[6],
                x0=ca.DM.zeros(nz),
                lam_x0=ca.DM.zeros(nz),
                lam_a0=ca.DM.zeros(v.conic.nnz_in(9)),
            )
            scatter = ca.DM.triplet(v.sel.tolist(), list(range(nz)), ca.DM.ones(nz), nw, nz)
            fn = ca.Function(
                "arm_mpc_rti",
                [wp, sh, pp],
                [qp[7] + ca.mtimes(scatter, sol["x"]), sol["cost"], sol["lam_a"], sol["lam_x"]],
                ["w_prev", "shift_s", "p"],
                ["w", "cost", "lam_a", "lam_x"],
            )
            buf, run, arrays = _bind(fn, [self.w_prev, self.shift, self.p])
            self.functions[mobile] = fn
            self._run[mobile] = (run, arrays[3])
            self._keep.append((fn, buf, arrays))  # alive as long as the buffers

    def call(self, w_prev: np.ndarray, shift_s: float, p: np.ndarray, mobile: bool) -> np.ndarray:
        run, w = self._run[mobile]
        self.w_prev[:] = w_prev
        self.shift[0] = shift_s
        self.p[:] = p
        run()
        return w.copy()


class _IpoptSolver:
    """The same OCPs solved to convergence by IPOPT, with ``_RtiSolver``'s call."""

    def __init__(
        self,
        variants: dict[bool, tuple[Any, ca.Function, ca.Function, ca.Function]],
        shift: ca.Function,
    ) -> None:
        self.variants, self.shift = variants, shift
        self._last = variants[False][0]

    def call(self, w_prev: np.ndarray, shift_s: float, p: np.ndarray, mobile: bool) -> np.ndarray:
        nlp, guess, expand, bounds = self.variants[mobile]
        w0 = self.shift(w_prev, shift_s)
        lbz, ubz, lbg, ubg = bounds.call([p])
        self._last = nlp
        args = {"x0": guess(w0, p), "p": p, "lbx": lbz, "ubx": ubz, "lbg": lbg, "ubg": ubg}
        return np.asarray(expand(nlp.call(args)["x"], p)).ravel()

    def stats(self) -> dict[str, Any]:
        return self._last.stats()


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
        self.nx = NXB + 2 * self.n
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
        effort = np.array([joints[j].effort for j in desc.arm.joints], dtype=float)
        self.tau_max = cfg.torque_margin * effort  # (n,) Nm, the planned-torque bound
        self.arm_rnea = arm_inverse_dynamics_function(desc, pin_model)
        self.tau_joints = self._torque_bounded_joints() if cfg.torque_limit else np.zeros(0, int)
        self.n_slack = 1 if len(self.tau_joints) else 0  # torque-bound slack, the last input
        self.nu = NB_U + self.n + self.n_slack
        self._build()
        self._pvec = np.zeros(self._np)  # parameter vector, filled in place each tick
        self.reset()

    # -- construction ---------------------------------------------------------------------
    def _torque_bounded_joints(self) -> np.ndarray:
        """Indices of the joints whose torque bound can matter: those whose largest
        inverse-dynamics torque over sampled extreme states (positions uniform in the
        limits, |omega| in [omega_max / 2, omega_max], |alpha| = alpha_max, roll and pitch
        within +-0.4 rad) reaches half the bound. For the others (e.g. FA_ROT: < 2 Nm of
        38 Nm) the bound is left out of the QP."""
        cfg, n, m = self.config, self.n, 4000
        rng = np.random.default_rng(0)
        q = rng.uniform(self.q_lower, self.q_upper, (m, n))
        qd = rng.choice([-1.0, 1.0], (m, n)) * rng.uniform(0.5, 1.0, (m, n)) * cfg.omega_max
        qdd = rng.choice([-1.0, 1.0], (m, n)) * cfg.alpha_max
        rp = rng.uniform(-0.4, 0.4, (m, 2))
        tau = np.asarray(self.arm_rnea.map(m)(rp.T, q.T, qd.T, qdd.T)).T
        return np.flatnonzero(np.abs(tau).max(axis=0) >= 0.5 * self.tau_max)

    def _build(self) -> None:
        cfg, K, n, nx, nu = self.config, self.K, self.n, self.nx, self.nu
        stride = nx + nu
        self._nw = nw = (K + 1) * nx + K * nu
        # Parameters: measured state x_0 (nx,), target trajectory (K+1, 3) row-major
        # (CasADi reshapes column-major, so its columns are p_ref,k), nominal posture (n,),
        # base model (6,).
        self._np = n_p = nx + 3 * (K + 1) + n + 6
        p = ca.SX.sym("p", n_p)

        # Bounds on the full stacked (K+1, nx+nu) layout; x_0 is fixed per tick.
        Lo = np.full((K + 1, stride), -np.inf)
        Hi = np.full((K + 1, stride), np.inf)
        Lo[1:, NXB : NXB + n], Hi[1:, NXB : NXB + n] = self.q_lower_mpc, self.q_upper_mpc
        Lo[1:, NXB + n : nx], Hi[1:, NXB + n : nx] = -cfg.omega_max, cfg.omega_max
        a0 = nx + NB_U
        Lo[:, a0 : a0 + n], Hi[:, a0 : a0 + n] = -cfg.alpha_max, cfg.alpha_max
        Lo[:, a0 + n :] = 0.0  # torque slack >= 0
        self._bounds: dict[bool, tuple[np.ndarray, np.ndarray]] = {}
        for mobile in (False, True):
            lo, hi = Lo.copy(), Hi.copy()
            v, wz = (cfg.v_max, cfg.w_z_max) if mobile else (0.0, 0.0)
            a, aw = (cfg.cmd_acc_max, cfg.cmd_yaw_acc_max) if mobile else (0.0, 0.0)
            lo[1:, I_C : I_C + 2], hi[1:, I_C : I_C + 2] = -v, v  # the command states
            lo[1:, I_C + 2], hi[1:, I_C + 2] = -wz, wz
            if not mobile:  # a pinned base: its velocity and command read zero
                lo[1:, I_V:NXB], hi[1:, I_V:NXB] = 0.0, 0.0
            lo[:, nx : nx + 2], hi[:, nx : nx + 2] = -a, a  # their rates
            lo[:, nx + 2], hi[:, nx + 2] = -aw, aw
            self._bounds[mobile] = (lo.ravel()[:nw].copy(), hi.ravel()[:nw].copy())
        # What a solve may return (1e-3 beyond the bounds, then clipped back).
        self._bounds_tol = {m: (lo - 1e-3, hi + 1e-3) for m, (lo, hi) in self._bounds.items()}

        self.torque_compiled = False
        rti = cfg.solver == "rti"
        ocps = {mobile: self._ocp(mobile, p, torque_inputs=rti) for mobile in (False, True)}
        if rti:
            tau_map = self._tau_jac_map() if self.n_slack else None
            parts = {m: self._rti(o) for m, o in ocps.items()}
            self.solver: Any = _RtiSolver(parts, tau_map, self._nw, self._np)
        else:
            wp, sh = ca.SX.sym("w_prev", nw), ca.SX.sym("shift_s")
            shift = ca.Function("shift", [wp, sh], [self._shift_expr(wp, sh)])
            self.solver = _IpoptSolver({m: self._ipopt(o) for m, o in ocps.items()}, shift)
        # End-effector positions of a whole plan (base poses (K+1, 6), joints (K+1, n)).
        bp, qs = ca.SX.sym("base", K + 1, NB), ca.SX.sym("q", K + 1, n)
        ee_rows = [self.ee_world(bp[k, :].T, qs[k, :].T).T for k in range(K + 1)]
        self._ee_plan = ca.Function("ee_plan", [bp, qs], [ca.vertcat(*ee_rows)])
        # Inverse-dynamics torques of a whole plan (roll/pitch (K, 2), q, qd, qdd (K, n)).
        rp = ca.SX.sym("rp", K, 2)
        qk, qdk, qddk = (ca.SX.sym(nm, K, n) for nm in ("q", "qd", "qdd"))
        rows = [
            self.arm_rnea(rp[k, :].T, qk[k, :].T, qdk[k, :].T, qddk[k, :].T).T for k in range(K)
        ]
        self._tau_plan = ca.Function("tau_plan", [rp, qk, qdk, qddk], [ca.vertcat(*rows)])

    def _ocp(self, mobile: bool, p: Any, torque_inputs: bool = False) -> _Ocp:
        """The OCP in the variables the solver sees. The base height, roll and pitch follow
        from ``x_0`` in closed form (no input moves them), so they are parameters, not QP
        states; with a welded base (``mobile`` False) the whole base pose is.

        ``torque_inputs``: the torque rows' values and Jacobians are the symbols
        ``ocp.torque_in`` (filled by ``_tau_jac_map`` from ``ocp.torque_args``)
        instead of the RNEA expressions, so ``jac_g`` is only valid for the RTI's QP."""
        cfg, W, n, K, dt = self.config, self.config.weights, self.n, self.K, self.dt
        nx, nu, n_s = self.nx, self.nu, self.n_slack
        # base states [p_x, p_y, yaw, v_x, v_y, w_z, c_x, c_y, c_wz], inputs the c rates
        nbx, nbu = (9, 3) if mobile else (0, 0)
        nxq, nuq = nbx + 2 * n, nbu + n + n_s
        nz = (K + 1) * nxq + K * nuq
        z = ca.SX.sym("z", nz)
        Xq = [z[k * (nxq + nuq) : k * (nxq + nuq) + nxq] for k in range(K + 1)]
        Uq = [z[k * (nxq + nuq) + nxq : (k + 1) * (nxq + nuq)] for k in range(K)]
        x0 = p[0:nx]
        o = nx
        target = ca.reshape(p[o : o + 3 * (K + 1)], 3, K + 1)
        q_nom = p[o + 3 * (K + 1) : o + 3 * (K + 1) + n]
        k1, k2, k3, h_des, k_v, k_w = (p[o + 3 * (K + 1) + n + i] for i in range(6))
        # Index of each solver variable in the full layout w = [x_0, u_0, x_1, ...].
        stride = nx + nu
        x_idx = ([0, 1, 5, *range(I_V, NXB)] if mobile else []) + list(range(NXB, nx))
        u_idx = ([0, 1, 2] if mobile else []) + list(range(NB_U, nu))
        sel: list[int] = []
        for k in range(K + 1):
            sel += [k * stride + i for i in x_idx]
            if k < K:
                sel += [k * stride + nx + i for i in u_idx]
        x0_q = x0[x_idx]

        full: list[Any] = []  # the full-layout plan as expressions of (z, p)
        base: list[Any] = []
        for k in range(K + 1):
            pz = h_des + (x0[2] - h_des) * ca.exp(-k1 * dt * k)
            rx, ry = x0[3] * ca.exp(-k2 * dt * k), x0[4] * ca.exp(-k3 * dt * k)
            px, py, yaw = (Xq[k][0], Xq[k][1], Xq[k][2]) if mobile else (x0[0], x0[1], x0[5])
            base.append(ca.vertcat(px, py, pz, rx, ry, yaw))
            full += [base[k], Xq[k][3:9] if mobile else ca.DM.zeros(NXB - NB), Xq[k][nbx:]]
            if k < K:
                full += [Uq[k][0:nbu] if mobile else ca.DM.zeros(NB_U), Uq[k][nbu:]]
        g: list[Any] = []  # constraints without the slack, torque rows once
        rows: list[int] = []  # row of g of each constraint, in the order of lbg/ubg
        slack_rows: list[tuple[int, int, float]] = []  # (constraint, z index, coefficient)
        res: list[Any] = []
        lbg: list[float] = []
        ubg: list[float] = []
        lin = np.zeros(nz)  # linear cost: the slack's L1 penalty
        jt = self.tau_joints
        nt = len(jt)
        tau_max = self.tau_max[jt]

        def add(exprs: list[Any], lo: list[float], hi: list[float]) -> None:
            for e in exprs:
                for i in range(e.shape[0]):
                    rows.append(len(g))
                    g.append(e[i])
            lbg.extend(lo)
            ubg.extend(hi)

        split = torque_inputs and n_s > 0
        tau_in = ca.SX.sym("tau", nt, K) if split else None
        jac_in = ca.SX.sym("tau_jac", nt, 3 * n * K) if split else None
        tau_args: list[list[Any]] = [[], [], [], []]  # roll/pitch, q, qd, qdd per node
        jt_rows: list[int] = []
        jt_cols: list[int] = []
        jt_vals: list[Any] = []
        ncon = [0] * (K + 1)
        for k in range(K):
            n_before = len(lbg)
            x, u, xn = Xq[k], Uq[k], Xq[k + 1]
            th, om, al = x[nbx : nbx + n], x[nbx + n :], u[nbu : nbu + n]
            gap = [
                th + dt * om + 0.5 * dt * dt * al - xn[nbx : nbx + n],
                om + dt * al - xn[nbx + n :],
            ]
            if mobile:
                vel, cmd, rate = x[3:6], x[6:9], u[0:3]
                kap = ca.vertcat(k_v, k_v, k_w)
                cmd_n, vel_n, moved = _lagged_command_step(vel, cmd, rate, kap, dt)
                yaw_mid = x[2] + 0.5 * moved[2]
                c, s = ca.cos(yaw_mid), ca.sin(yaw_mid)
                gap = [
                    x[0] + (c * moved[0] - s * moved[1]) - xn[0],
                    x[1] + (s * moved[0] + c * moved[1]) - xn[1],
                    x[2] + moved[2] - xn[2],
                    vel_n - xn[3:6],
                    cmd_n - xn[6:9],
                    *gap,
                ]
            add(gap, [0.0] * nxq, [0.0] * nxq)  # gap_k
            if mobile:  # con_k: |c_xy,k+1|^2 <= v_max^2 (linear in x_k, u_k)
                c_next = x[6:8] + dt * u[0:2]
                add([c_next[0] ** 2 + c_next[1] ** 2], [-np.inf], [cfg.v_max**2])
                res.append(math.sqrt(W.cmd_rate_xy * dt) * u[0:2])
                res.append(math.sqrt(W.cmd_rate_wz * dt) * u[2])
            if n_s:  # con_k: tau - s <= tau_max, tau + s >= -tau_max (s_k >= 0)
                i_s = k * (nxq + nuq) + nxq + nbu + n
                first = len(g)
                for lst, e in zip(tau_args, (base[k][3:5], th, om, al), strict=True):
                    lst.append(e)
                if tau_in is not None and jac_in is not None:
                    tau = tau_in[:, k]
                    i_x, i_u = k * (nxq + nuq) + nbx, k * (nxq + nuq) + nxq + nbu
                    cols = [*range(i_x, i_x + 2 * n), *range(i_u, i_u + n)]
                    for i in range(nt):
                        for c, col in enumerate(cols):
                            jt_rows.append(first + i)
                            jt_cols.append(col)
                            jt_vals.append(jac_in[i, k * 3 * n + c])
                else:
                    tau = self.arm_rnea(base[k][3:5], th, om, al)[jt.tolist()]
                add([tau], [-np.inf] * nt, list(tau_max))
                for i in range(nt):  # the same rows again for the lower bound
                    rows.append(first + i)
                lbg.extend(-tau_max)
                ubg.extend([np.inf] * nt)
                c0 = len(lbg) - 2 * nt
                slack_rows += [(c0 + i, i_s, -1.0) for i in range(nt)]
                slack_rows += [(c0 + nt + i, i_s, 1.0) for i in range(nt)]
                lin[i_s] = cfg.torque_penalty * dt
                res.append(math.sqrt(_SLACK_QUADRATIC * dt) * z[i_s])
            res.append(math.sqrt(W.alpha * dt) * al)
            ncon[k] = len(lbg) - n_before - nxq
        for k in range(1, K + 1):
            x = Xq[k]
            ee = self.ee_world(base[k], x[nbx : nbx + n])
            w_ee = W.ee * dt + (W.ee_terminal if k == K else 0.0)
            w_om = W.omega * dt + (W.omega_terminal if k == K else 0.0)
            res.append(math.sqrt(w_ee) * (ee - target[:, k]))
            res.append(math.sqrt(W.q_dev * dt) * (x[nbx : nbx + n] - q_nom))
            res.append(math.sqrt(w_om) * x[nbx + n :])
            if mobile:  # the command itself: the base moves when the arm alone falls short
                res.append(math.sqrt(W.v_xy * dt) * x[6:8])
                res.append(math.sqrt(W.w_z * dt) * x[8])
        lbw, ubw = self._bounds[mobile]
        # g = P g_core + S z: P repeats the torque rows, S adds the slack.
        g_core = ca.vertcat(*g)
        nc = len(rows)
        P = ca.DM.triplet(list(range(nc)), rows, ca.DM.ones(nc), nc, len(g))
        ci, zi, cv = zip(*slack_rows, strict=True) if slack_rows else ((), (), ())
        S = ca.DM.triplet(list(ci), list(zi), ca.DM(list(cv)), nc, nz)
        J_core = ca.jacobian(g_core, z)
        if jt_vals:
            J_core = J_core + ca.SX.triplet(jt_rows, jt_cols, ca.vertcat(*jt_vals), len(g), nz)
        return _Ocp(
            z=z,
            p=p,
            r=ca.vertcat(*res),
            g=P @ g_core + S @ z,
            jac_g=P @ J_core + S,
            lbg=np.array(lbg),
            ubg=np.array(ubg),
            lbz=lbw[sel],
            ubz=ubw[sel],
            lin=lin,
            w_full=ca.vertcat(*full),
            sel=np.array(sel),
            x0_q=x0_q,
            nxq=nxq,
            nuq=nuq,
            ncon=ncon,
            torque_in=(tau_in, jac_in) if tau_in is not None else None,
            torque_args=[ca.horzcat(*a) for a in tau_args] if n_s else None,
        )

    def _rti(self, ocp: _Ocp) -> _RtiParts:
        """The pieces of one real-time iteration on ``ocp`` (see ``_RtiParts``)."""
        cfg, K, nxq, z, p = self.config, self.K, ocp.nxq, ocp.z, ocp.p
        Jr = ca.jacobian(ocp.r, z)
        H = Jr.T @ Jr
        grad = Jr.T @ ocp.r + ca.DM(ocp.lin)
        lbx = ca.vertcat(ca.DM.zeros(nxq), ca.DM(ocp.lbz[nxq:]) - z[nxq:])
        ubx = ca.vertcat(ca.DM.zeros(nxq), ca.DM(ocp.ubz[nxq:]) - z[nxq:])
        lba, uba = ca.DM(ocp.lbg) - ocp.g, ca.DM(ocp.ubg) - ocp.g
        qp_in = [z, p, *(ocp.torque_in or ())]
        qp = ca.Function("arm_mpc_qp", qp_in, [H, grad, ocp.jac_g, lba, uba, lbx, ubx, ocp.w_full])
        wp, sh = ca.SX.sym("w_prev", self._nw), ca.SX.sym("shift_s")
        wg = self._shift_expr(wp, sh)
        z_lin = ca.Function(
            "arm_mpc_guess", [wp, sh, p], [ca.vertcat(ocp.x0_q, wg[ocp.sel[nxq:].tolist()])]
        )
        tau_args = None
        if ocp.torque_args is not None:
            tau_args = ca.Function("arm_mpc_tau_args", [z, p], ocp.torque_args)
        conic = ca.conic(
            "arm_mpc_hpipm",
            "hpipm",
            {"h": H.sparsity(), "a": ocp.jac_g.sparsity()},
            {
                "N": K,
                "nx": [nxq] * (K + 1),
                "nu": [ocp.nuq] * K + [0],
                "ng": ocp.ncon,
                "print_time": False,
                "error_on_fail": False,
                "hpipm": {
                    "mode": "speed_abs",
                    "iter_max": cfg.qp_iter_max,
                    "mu0": cfg.qp_mu0,
                    "res_m_max": cfg.qp_tol,
                },
            },
        )
        return _RtiParts(z_lin, tau_args, qp, conic, ocp.sel)

    def _tau_jac_map(self) -> ca.Function:
        """``(roll/pitch (2, K), q, qd, qdd (n, K)) -> (tau (nt, K), [dtau_k/d(q, qd,
        qdd)]_k (nt, 3 n K))`` for the bounded joints at every node: the torque rows of
        the QP. Compiled to C when ``config.compile_torque`` (``_compiled``: ~8x faster
        than CasADi's virtual machine, ~0.15 ms a tick for the heavy arm)."""
        n, jt = self.n, self.tau_joints.tolist()
        rp, q, qd, qdd = (
            ca.SX.sym("rp", 2),
            ca.SX.sym("q", n),
            ca.SX.sym("qd", n),
            ca.SX.sym("qdd", n),
        )
        tau = self.arm_rnea(rp, q, qd, qdd)[jt]
        jac = ca.densify(ca.jacobian(tau, ca.vertcat(q, qd, qdd)))
        fn = ca.Function("alma_arm_tau_jac", [rp, q, qd, qdd], [tau, jac])
        compiled = _compiled(fn) if self.config.compile_torque else None
        self.torque_compiled = compiled is not None
        return (compiled or fn).map(self.K)

    def _ipopt(self, ocp: _Ocp) -> tuple[Any, ca.Function, ca.Function, ca.Function]:
        """IPOPT on ``ocp`` (converged, for comparisons), with the maps full -> solver
        variables (``x_0`` from ``p``), solver variables -> full and the bounds."""
        z, p, nxq = ocp.z, ocp.p, ocp.nxq
        f = 0.5 * ca.sumsqr(ocp.r) + ca.dot(ca.DM(ocp.lin), z)
        opts: dict[str, Any] = {
            "print_time": False,
            "error_on_fail": False,
            "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-8, "max_iter": 200},
        }
        nlp = ca.nlpsol("arm_mpc_ipopt", "ipopt", {"x": z, "p": p, "f": f, "g": ocp.g}, opts)
        wg = ca.SX.sym("w_guess", self._nw)
        guess = ca.Function("guess", [wg, p], [ca.vertcat(ocp.x0_q, wg[ocp.sel[nxq:].tolist()])])
        bounds = ca.Function(
            "bounds",
            [p],
            [
                ca.vertcat(ocp.x0_q, ca.DM(ocp.lbz[nxq:])),
                ca.vertcat(ocp.x0_q, ca.DM(ocp.ubz[nxq:])),
                ca.DM(ocp.lbg),
                ca.DM(ocp.ubg),
            ],
        )
        return nlp, guess, ca.Function("expand", [z, p], [ocp.w_full]), bounds

    # -- plan layout ----------------------------------------------------------------------
    def _split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``w`` -> states X (K+1, nx) and inputs U (K, nu)."""
        Z = np.concatenate([w, np.zeros(self.nu)]).reshape(self.K + 1, self.nx + self.nu)
        return Z[:, : self.nx], Z[: self.K, self.nx :]

    def _join(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        Z = np.concatenate([X, np.vstack([U, np.zeros((1, self.nu))])], axis=1)
        return Z.ravel()[: self._nw].copy()

    def _resting(self, base_pose: np.ndarray, q: np.ndarray) -> np.ndarray:
        X = np.tile(
            np.concatenate([base_pose, np.zeros(NXB - NB), q, np.zeros(self.n)]), (self.K + 1, 1)
        )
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
        Xn[:, NXB : NXB + n] = np.clip(Xn[:, NXB : NXB + n], self.q_lower_mpc, self.q_upper_mpc)
        return self._join(Xn, Un)

    def _shift_expr(self, w: Any, s: Any) -> Any:
        """``_shifted(w, s)`` as a CasADi expression for ``0 <= s < dt`` (each node stays
        in its interval), without the final clip into the joint limits (irrelevant for a
        warm start): joint states on the piecewise-quadratic plan, base states linearly,
        inputs held, the last node at rest once ``s > 0``."""
        K, n, nx, nu, dt = self.K, self.n, self.nx, self.nu, self.dt
        stride = nx + nu
        X = [w[k * stride : k * stride + nx] for k in range(K + 1)]
        out = []
        for k in range(K):
            x, x1, u = X[k], X[k + 1], w[k * stride + nx : (k + 1) * stride]
            a, om = u[NB_U : NB_U + n], x[NXB + n :]
            out += [
                x[0:NXB] + (s / dt) * (x1[0:NXB] - x[0:NXB]),
                x[NXB : NXB + n] + s * om + 0.5 * s * s * a,
                om + s * a,
                u,
            ]
        # The last node: at s = 0 the end of the last interval (X[K] for a plan that keeps
        # its dynamics), past the horizon (s > 0) the final state at rest.
        x, u = X[K - 1], w[(K - 1) * stride + nx : K * stride]
        a, om = u[NB_U : NB_U + n], x[NXB + n :]
        end = ca.vertcat(X[K][0:NXB], x[NXB : NXB + n] + dt * om + 0.5 * dt * dt * a, om + dt * a)
        rest = ca.vertcat(X[K][0 : NXB + n], ca.DM.zeros(n))
        out.append(ca.if_else(s > 1e-9, rest, end))
        return ca.vertcat(*out)

    # -- state ----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the previous plan (the next ``step`` starts from a resting guess)."""
        self._w_prev: np.ndarray | None = None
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
        X[:, NXB : NXB + self.n] = q + (10 * s**3 - 15 * s**4 + 6 * s**5) * dq
        X[:, NXB + self.n :] = (30 * s**2 - 60 * s**3 + 30 * s**4) / T * dq
        acc = (60 * s - 180 * s**2 + 120 * s**3) / T**2 * dq
        U[:, NB_U : NB_U + self.n] = np.clip(
            acc[:-1], -self.config.alpha_max, self.config.alpha_max
        )
        self._w_prev, self._t_prev = self._join(X, U), None

    # -- per tick -------------------------------------------------------------------------
    def step(
        self,
        base_pose: np.ndarray,
        q: np.ndarray,
        qd: np.ndarray,
        target_w: np.ndarray,
        t: float | None = None,
        base_twist: np.ndarray | None = None,
        command: np.ndarray | None = None,
    ) -> MpcResult:
        """One MPC tick (see the class doc). ``t`` is the absolute time (s); when None the
        tick is one node after the previous one. ``base_twist`` (3,): the measured base
        velocity ``(v_x, v_y, w_z)`` in the heading frame (None: the previous plan's
        prediction). ``command`` (3,): the base command the policy is following now, when
        it is not this MPC's (a manual override); None continues the previous plan's
        command, so the command is continuous from tick to tick."""
        t_start = (time.perf_counter(), time.thread_time())
        try:
            return self._step(base_pose, q, qd, target_w, t, t_start, base_twist, command)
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
        base_twist: Any = None,
        command: Any = None,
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

        nx = self.nx
        mobile = bool(self.mobile_base)
        lbw, ubw = self._bounds[mobile]
        pvec = self._pvec
        pvec[0:NB] = b
        pvec[I_V:I_C], pvec[I_C:NXB] = self._base_motion(t_now, base_twist, command)
        pvec[NXB : NXB + n] = q_c
        pvec[NXB + n : nx] = qd_c
        pvec[nx : nx + target.size] = target.ravel()
        pvec[nx + target.size : nx + target.size + n] = self.q_nominal
        pvec[-6:] = self.base_params.as_array()
        # Initial guess: the previous plan shifted by the elapsed time (by the solver for
        # less than a node, the usual case).
        shift = 0.0
        if self._w_prev is None:
            w_prev = self._resting(b, q_c)
        elif self._t_prev is None:
            w_prev = self._w_prev
        else:
            shift = max(0.0, t_now - self._t_prev)
            w_prev = self._w_prev
            if shift >= self.dt:
                w_prev, shift = self._shifted(w_prev, shift), 0.0
        try:
            w = self.solver.call(w_prev, shift, pvec, mobile)
        except Exception as e:  # CasADi raises RuntimeError on internal failures
            return self._fallback(t_now, t_start, MpcStatus.FALLBACK, f"solver raised: {e}")
        lo_tol, hi_tol = self._bounds_tol[mobile]
        if not (np.isfinite(w).all() and (w >= lo_tol).all() and (w <= hi_tol).all()):
            return self._fallback(t_now, t_start, MpcStatus.FALLBACK, "solve not finite/feasible")
        np.clip(w, lbw, ubw, out=w)
        if self.n_slack and w[nx + self.nu - 1] > 1e-2:  # the first interval's slack
            notes.append(f"torque bound exceeded by {w[nx + self.nu - 1]:.2f} Nm")
        self._w_prev, self._t_prev, self._target_prev = w, t_now, target
        res = self._result(w, t_now, target, target_err, t_start, status, "; ".join(notes))
        self._last = res
        return res

    def _vector3(self, v: Any) -> np.ndarray | None:
        try:
            a = np.asarray(v, dtype=float).reshape(3)
        except (ValueError, TypeError):
            return None
        return a if np.all(np.isfinite(a)) else None

    def _base_motion(self, t_now: float, base_twist: Any, command: Any) -> tuple[np.ndarray, ...]:
        """The base velocity and command at ``t_now`` (the MPC's initial state): the
        measured twist, or the previous plan's prediction; the caller's command, or the
        previous plan's command at ``t_now`` (so it is continuous), or, with no plan yet,
        the measured velocity. The command is clamped into its bounds."""
        cfg = self.config
        v_pred = c_prev = None
        if self._w_prev is not None and self._t_prev is not None:
            X, U = self._split(self._w_prev)
            s = min(max(t_now - self._t_prev, 0.0), self.K * self.dt)
            k = min(int(s / self.dt), self.K - 1)
            f = s / self.dt - k
            v_pred = X[k, I_V:I_C] + f * (X[k + 1, I_V:I_C] - X[k, I_V:I_C])
            c_prev = X[k, I_C:NXB] + (s - k * self.dt) * U[k, 0:NB_U]
        elif self._w_prev is not None:  # a warm start: its command
            v_pred = c_prev = self._split(self._w_prev)[0][0, I_C:NXB]
        v0 = self._vector3(base_twist)
        if v0 is None:
            v0 = v_pred if v_pred is not None else np.zeros(3)
        c0 = self._vector3(command)
        if c0 is None:
            c0 = c_prev if c_prev is not None else v0
        c0 = np.array(c0, dtype=float)
        speed = math.hypot(c0[0], c0[1])
        if speed > cfg.v_max:
            c0[0:2] *= cfg.v_max / speed
        c0[2] = min(max(c0[2], -cfg.w_z_max), cfg.w_z_max)
        return v0, c0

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
                tg = np.repeat(tg[None, :], K + 1, axis=0)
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
                fill = np.repeat(np.asarray(self.ee_world(b, q)).reshape(1, 3), K + 1, axis=0)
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

    def _tau_of_plan(self, res: MpcResult) -> np.ndarray:
        bp = res.base_pose[:-1, 3:5]
        return np.asarray(self._tau_plan(bp, res.q[:-1], res.qd[:-1], res.qdd))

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
        cmd = X[0, I_C:NXB].copy()
        speed = math.hypot(cmd[0], cmd[1])
        if speed > cfg.v_max:  # the linearised disc constraint can overshoot for one tick
            cmd[0:2] *= cfg.v_max / speed
        cmd[2] = min(max(cmd[2], -cfg.w_z_max), cfg.w_z_max)
        return MpcResult(
            t0=t_now,
            t=self.t_grid.copy(),
            q=X[:, NXB : NXB + n].copy(),
            qd=X[:, NXB + n :].copy(),
            qdd=U[:, NB_U : NB_U + n].copy(),
            base_pose=X[:, 0:NB].copy(),
            base_cmd=cmd,
            base_vel=X[:, I_V:I_C].copy(),
            base_cmd_plan=X[:, I_C:NXB].copy(),
            base_cmd_rate=U[:, 0:NB_U].copy(),
            target_w=target.copy(),
            target_error_m=target_err,
            solve_time_s=time.perf_counter() - t_start[0],
            cpu_time_s=time.thread_time() - t_start[1],
            status=status,
            message=message,
            ee_fn=self._ee_of_plan,
            tau_fn=self._tau_of_plan,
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
        X[:, I_V:NXB] = 0.0
        w = self._join(X, U)
        self._w_prev, self._t_prev = w, t_now
        target = self._target_prev
        if target is None:
            target = self._ee_of_plan(X[:, 0:NB], X[:, NXB : NXB + self.n])
        res = self._result(w, t_now, target, 0.0, t_start, status, msg)
        self._last = res
        return res
