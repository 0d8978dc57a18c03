"""What ``ArmMpc`` builds once per arm configuration: which joints' torque bounds can
matter, the plan's variable bounds, the solver of the transcribed problem, and the
functions that evaluate a whole plan (its end-effector path and its torques)."""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from lab.control.mpc.config import I_C, I_V, NB, NB_U, NXB, MpcConfig
from lab.control.mpc.ocp import ArmProblem, shift_expr, transcribe
from lab.control.mpc.solvers import IpoptSolver, RtiSolver, ipopt_parts, rti_parts, tau_jac_map


def torque_bounded_joints(arm_rnea: ca.Function, q_lower: np.ndarray, q_upper: np.ndarray,
                          tau_max: np.ndarray, cfg: MpcConfig) -> np.ndarray:  # fmt: skip
    """Indices of the joints whose torque bound can matter: those whose largest
    inverse-dynamics torque over sampled extreme states (positions uniform in the
    limits, |omega| in [omega_max / 2, omega_max], |alpha| = alpha_max, roll and pitch
    within +-0.4 rad, nothing in the hand) reaches half the bound. For the others (e.g.
    FA_ROT, under 2 Nm) the bound is left out of the QP."""
    n, m = len(q_lower), 4000
    rng = np.random.default_rng(0)
    q = rng.uniform(q_lower, q_upper, (m, n))
    qd = rng.choice([-1.0, 1.0], (m, n)) * rng.uniform(0.5, 1.0, (m, n)) * cfg.omega_max
    qdd = rng.choice([-1.0, 1.0], (m, n)) * cfg.alpha_max
    rp = rng.uniform(-0.4, 0.4, (m, 2))
    tau = np.asarray(arm_rnea.map(m)(rp.T, q.T, qd.T, qdd.T, np.zeros((1, m)))).T
    return np.flatnonzero(np.abs(tau).max(axis=0) >= 0.5 * tau_max)


def plan_bounds(cfg: MpcConfig, n: int, nx: int, nu: int, K: int, q_lower: np.ndarray,
                q_upper: np.ndarray) -> dict[bool, tuple[np.ndarray, np.ndarray]]:  # fmt: skip
    """Bounds on the full stacked plan ``[x_0, u_0, ..., x_K]`` for a mobile (True) and a
    pinned (False) base: joint positions in ``[q_lower, q_upper]``, speeds within
    ``omega_max``, accelerations within ``alpha_max``, the torque slack non-negative; the
    base command within ``v_max`` / ``w_z_max`` and its rates within the command
    accelerations, all zero for a pinned base (whose velocity reads zero too). ``x_0`` is
    left free: the tick fixes it."""
    stride = nx + nu
    nw = (K + 1) * nx + K * nu
    Lo = np.full((K + 1, stride), -np.inf)
    Hi = np.full((K + 1, stride), np.inf)
    Lo[1:, NXB : NXB + n], Hi[1:, NXB : NXB + n] = q_lower, q_upper
    Lo[1:, NXB + n : nx], Hi[1:, NXB + n : nx] = -cfg.omega_max, cfg.omega_max
    a0 = nx + NB_U
    Lo[:, a0 : a0 + n], Hi[:, a0 : a0 + n] = -cfg.alpha_max, cfg.alpha_max
    Lo[:, a0 + n :] = 0.0  # torque slack >= 0
    bounds: dict[bool, tuple[np.ndarray, np.ndarray]] = {}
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
        bounds[mobile] = (lo.ravel()[:nw].copy(), hi.ravel()[:nw].copy())
    return bounds


def build_solver(prob: ArmProblem, p: Any) -> tuple[Any, bool]:
    """The solver of both variants (pinned, mobile) of the problem in the parameters
    ``p``: the real-time iteration (``MpcConfig.solver`` "rti") or IPOPT; and whether the
    torque rows run compiled."""
    cfg, nw = prob.config, prob.nw
    rti = cfg.solver == "rti"
    ocps = {m: transcribe(prob, m, p, torque_inputs=rti) for m in (False, True)}
    if rti:
        tau_map, compiled = None, False
        if prob.n_slack:
            tau_map, compiled = tau_jac_map(prob)
        parts = {m: rti_parts(prob, o) for m, o in ocps.items()}
        return RtiSolver(parts, tau_map, nw, prob.layout.size, cfg.compile_qp), compiled
    wp, sh = ca.SX.sym("w_prev", nw), ca.SX.sym("shift_s")
    shift = ca.Function("shift", [wp, sh], [shift_expr(prob, wp, sh)])
    return IpoptSolver({m: ipopt_parts(prob, o) for m, o in ocps.items()}, shift), False


def plan_functions(ee_world: ca.Function, arm_rnea: ca.Function, K: int,
                   n: int) -> tuple[ca.Function, ca.Function]:  # fmt: skip
    """``ee_plan(base (K+1, 6), q (K+1, n)) -> (K+1, 3)``, the end-effector along a plan, and
    ``tau_plan(roll/pitch (K, 2), q, qd, qdd (K, n), load) -> (K, n)``, its inverse-dynamics
    torques with ``load`` (kg) in the hand."""
    bp, qs = ca.SX.sym("base", K + 1, NB), ca.SX.sym("q", K + 1, n)
    ee_rows = [ee_world(bp[k, :].T, qs[k, :].T).T for k in range(K + 1)]
    ee_plan = ca.Function("ee_plan", [bp, qs], [ca.vertcat(*ee_rows)])
    rp = ca.SX.sym("rp", K, 2)
    qk, qdk, qddk = (ca.SX.sym(nm, K, n) for nm in ("q", "qd", "qdd"))
    load = ca.SX.sym("load")
    rows = [arm_rnea(rp[k, :].T, qk[k, :].T, qdk[k, :].T, qddk[k, :].T, load).T for k in range(K)]
    return ee_plan, ca.Function("tau_plan", [rp, qk, qdk, qddk, load], [ca.vertcat(*rows)])
