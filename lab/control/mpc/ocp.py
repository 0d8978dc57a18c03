"""The arm MPC's optimal control problem (paper Sec. III-B, eq. 2-3), transcribed for
the solvers.

Model (paper eq. 2-3, with the base's horizontal motion as the policy follows its
command), for an arm of ``n`` joints on ALMA's base::

    x = [p_x, p_y, p_z, r_x, r_y, r_z, v_x, v_y, w_z, c_x, c_y, c_wz,
         theta_1..n, omega_1..n]                                     (12 + 2n,)
    u = [c_x', c_y', c_wz', alpha_1..n (, s)]                        (3 + n (+ 1),)

    (p_x, p_y)' = R_z(r_z) (v_x, v_y)      r_z' = w_z
    (p_z, r_x, r_y)(t) = y_rest(t) + (y(t0) - y_rest(t0)) exp(-(kappa_1, kappa_2, kappa_3) t)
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
``lagged_command_step`` gives ``c+``, ``v+`` and the interval's displacement ``D``
(integral of the velocity) in closed form::

    p_xy+ = p_xy + R_z(r_z + D_wz / 2) D_xy,   r_z+ = r_z + D_wz,   c+ = c + dt u_c
    (p_z, r_x, r_y)_k = y_rest,k + ((p_z, r_x, r_y)_0 - y_rest,0) exp(-kappa k dt)
    theta+ = theta + dt omega + dt^2 alpha / 2,        omega+ = omega + dt alpha

The pose the base rests at, ``y_rest,k`` at each node, is a parameter of each tick
(``lab.control.mpc.base_motion``: the measured pose filtered, plus the gait's ripple).
Paper eq. 3 relaxes the base to a nominal pose (``h_des``, level): ``y_rest = (h_des, 0,
0)``. A base carrying an arm does not level: under the arm's load the policy keeps it
sagged and tilted, and a plan that expects it to level puts the end-effector on the
target by a base motion that never comes, with the arm short of it by the difference
(``MpcConfig.base_rest`` chooses).

The end-effector sees the base swaying as the gait rocks it, ``(p_x, p_y, r_z)_k +
delta_k``, with ``delta_k`` the sway still to come at node ``k`` (a parameter,
``base_motion``; zero without a gait); the plan's states and the station-keeping anchor
are the smooth motion.

Cost (a sum of squares, so Gauss-Newton applies); ``p_ee(x)`` is the end-effector position
in the world frame (``lab.robot.casadi_kinematics.ee_world_function``) and ``p_ref,k`` the
caller's target trajectory sampled on the MPC's time grid (a preview of the moving target;
without it a moving target is tracked ~10x worse)::

    J = sum_{k=1}^{K} dt [ w_ee |p_ee(x_k) - p_ref,k|^2 + w_q |theta_k - theta_nom|^2
                           + w_omega |omega_k|^2 + w_v |c_xy,k|^2 + w_wz c_wz,k^2 ]
      + sum_{k=0}^{K-1} dt [ w_dv |c_xy,k'|^2 + w_dw c_wz,k'^2 + w_alpha |alpha_k|^2 ]
                                  (w_alpha in the mobile variant: MpcWeights.alpha_walking,
                                   or alpha_station while the base is held at an anchor)
      + sum_{k=1}^{K} dt [ w_a |p_xy,k - a_xy|^2 + w_ay (r_z,k - a_yaw)^2 ]
                                  (station keeping, mobile variant; w_a = 0 without anchor)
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
prediction's model), ``tau_max = torque_margin * effort`` (0.7 x 40 = 28 Nm). The margin
is what the joint controller keeps beyond the plan: for its feedback, and for the load the
model leaves out. The base is taken as fixed, but a trotting base accelerates vertically by
several m/s^2, which scales the arm's gravity torque by (g + a_z) / g, and the heavy arm's
holding torque stretched out horizontally comes close to the drives' limit. With a bound
near the limit the drives saturate at every step in such postures and the arm shakes
against its joint limits, which shakes the base. The slack ``s_k`` (the last input) with the
exact L1 penalty ``rho = torque_penalty`` keeps the QP feasible from any measured state; it
is zero whenever the bound can be met. ``x_0`` is fixed, so the first interval's torque is
linear in ``alpha_0`` and the QP meets it exactly: the executed torques respect the bound
(``python -m lab.bench.mpc`` prints the largest, with and without it). Later nodes are
linearised once a tick, so right after a jump, and near postures whose holding torque is at
the bound, they can exceed it by several Nm for some ticks. Bounded joints: those whose
torque over sampled extreme states reaches half the bound
(``ArmMpc._torque_bounded_joints``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from lab.control.mpc.config import I_V, N_BASE_PARAMS, N_REST, NB, NB_U, NXB, MpcConfig

_SLACK_QUADRATIC = 1.0  # 1/(Nm^2 s): quadratic weight on the torque slack (strict convexity)


@dataclass(frozen=True)
class ArmProblem:
    """What the transcription needs of one arm configuration: sizes (``n`` joints, ``nx``
    states, ``nu`` inputs, ``K`` intervals of ``dt``, ``nw`` plan variables, ``n_p``
    parameters, ``n_slack`` torque slacks), the torque-bounded joints and their bounds
    (Nm), the end-effector and inverse-dynamics functions, and the plan's variable bounds
    for a mobile (True) and a pinned (False) base."""

    config: MpcConfig
    n: int
    nx: int
    nu: int
    K: int
    dt: float
    nw: int
    n_p: int
    n_slack: int
    tau_joints: np.ndarray
    tau_max: np.ndarray
    ee_world: ca.Function
    arm_rnea: ca.Function
    bounds: dict[bool, tuple[np.ndarray, np.ndarray]]


def lagged_command_step(vel: Any, cmd: Any, rate: Any, kappa: Any, dt: float) -> tuple:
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


@dataclass(frozen=True)
class Ocp:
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


def transcribe(prob: ArmProblem, mobile: bool, p: Any, torque_inputs: bool = False) -> Ocp:
    """The OCP in the variables the solver sees. The base height, roll and pitch follow
    from ``x_0`` in closed form (no input moves them), so they are parameters, not QP
    states; with a welded base (``mobile`` False) the whole base pose is.

    ``torque_inputs``: the torque rows' values and Jacobians are the symbols
    ``ocp.torque_in`` (filled by ``solvers.tau_jac_map`` from ``ocp.torque_args``)
    instead of the RNEA expressions, so ``jac_g`` is only valid for the RTI's QP."""
    cfg, W, n, K, dt = prob.config, prob.config.weights, prob.n, prob.K, prob.dt
    nx, nu, n_s = prob.nx, prob.nu, prob.n_slack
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
    o_b = o + 3 * (K + 1) + n
    k1, k2, k3, _, k_v, k_w = (p[o_b + i] for i in range(N_BASE_PARAMS))
    o_r = o_b + N_BASE_PARAMS
    # column k: the rest pose (p_z, r_x, r_y) and the sway still to come (dx, dy, dyaw)
    rest = ca.reshape(p[o_r : o_r + N_REST * (K + 1)], N_REST, K + 1)
    o_a = o_r + N_REST * (K + 1)
    anchor, w_anchor = p[o_a : o_a + 3], p[o_a + 3 : o_a + 5]
    w_alpha = p[o_a + 5]  # the arm's acceleration weight on a base that may walk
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
        pz = rest[0, k] + (x0[2] - rest[0, 0]) * ca.exp(-k1 * dt * k)
        rx = rest[1, k] + (x0[3] - rest[1, 0]) * ca.exp(-k2 * dt * k)
        ry = rest[2, k] + (x0[4] - rest[2, 0]) * ca.exp(-k3 * dt * k)
        px, py, yaw = (Xq[k][0], Xq[k][1], Xq[k][2]) if mobile else (x0[0], x0[1], x0[5])
        # the smooth base (the solver's states) in the plan, the swaying one under the arm
        base.append(ca.vertcat(px + rest[3, k], py + rest[4, k], pz, rx, ry, yaw + rest[5, k]))
        smooth = ca.vertcat(px, py, pz, rx, ry, yaw)
        full += [smooth, Xq[k][3:9] if mobile else ca.DM.zeros(NXB - NB), Xq[k][nbx:]]
        if k < K:
            full += [Uq[k][0:nbu] if mobile else ca.DM.zeros(NB_U), Uq[k][nbu:]]
    g: list[Any] = []  # constraints without the slack, torque rows once
    rows: list[int] = []  # row of g of each constraint, in the order of lbg/ubg
    slack_rows: list[tuple[int, int, float]] = []  # (constraint, z index, coefficient)
    res: list[Any] = []
    lbg: list[float] = []
    ubg: list[float] = []
    lin = np.zeros(nz)  # linear cost: the slack's L1 penalty
    jt = prob.tau_joints
    nt = len(jt)
    tau_max = prob.tau_max[jt]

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
            cmd_n, vel_n, moved = lagged_command_step(vel, cmd, rate, kap, dt)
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
                tau = prob.arm_rnea(base[k][3:5], th, om, al)[jt.tolist()]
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
        if mobile:  # the walking base's weight, or the held base's (station keeping)
            res.append(ca.sqrt(w_alpha * dt) * al)
        else:
            res.append(math.sqrt(W.alpha * dt) * al)
        ncon[k] = len(lbg) - n_before - nxq
    for k in range(1, K + 1):
        x = Xq[k]
        ee = prob.ee_world(base[k], x[nbx : nbx + n])
        w_ee = W.ee * dt + (W.ee_terminal if k == K else 0.0)
        w_om = W.omega * dt + (W.omega_terminal if k == K else 0.0)
        res.append(math.sqrt(w_ee) * (ee - target[:, k]))
        res.append(math.sqrt(W.q_dev * dt) * (x[nbx : nbx + n] - q_nom))
        res.append(math.sqrt(w_om) * x[nbx + n :])
        if mobile:  # the command itself: the base moves when the arm alone falls short
            res.append(math.sqrt(W.v_xy * dt) * x[6:8])
            res.append(math.sqrt(W.w_z * dt) * x[8])
            res.append(ca.sqrt(w_anchor[0] * dt) * (x[0:2] - anchor[0:2]))
            res.append(ca.sqrt(w_anchor[1] * dt) * (x[2] - anchor[2]))
    lbw, ubw = prob.bounds[mobile]
    # g = P g_core + S z: P repeats the torque rows, S adds the slack.
    g_core = ca.vertcat(*g)
    nc = len(rows)
    P = ca.DM.triplet(list(range(nc)), rows, ca.DM.ones(nc), nc, len(g))
    ci, zi, cv = zip(*slack_rows, strict=True) if slack_rows else ((), (), ())
    S = ca.DM.triplet(list(ci), list(zi), ca.DM(list(cv)), nc, nz)
    J_core = ca.jacobian(g_core, z)
    if jt_vals:
        J_core = J_core + ca.SX.triplet(jt_rows, jt_cols, ca.vertcat(*jt_vals), len(g), nz)
    return Ocp(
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


def shift_expr(prob: ArmProblem, w: Any, s: Any) -> Any:
    """``ArmMpc._shifted(w, s)`` as a CasADi expression for ``0 <= s < dt`` (each node stays
    in its interval), without the final clip into the joint limits (irrelevant for a
    warm start): joint states on the piecewise-quadratic plan, base states linearly,
    inputs held, the last node at rest once ``s > 0``."""
    K, n, nx, nu, dt = prob.K, prob.n, prob.nx, prob.nu, prob.dt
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
