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
                                  (w_ee, w_omega: MpcWeights.ee, omega while the base may
                                   walk; ee_station, omega_station while it is held at an
                                   anchor, or pinned)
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
``c_x^2 + c_y^2 + (v_max^2 - v_max_turning^2) (c_wz / w_z_max)^2 <= v_max^2`` (the
policy's command range, narrower while turning; imposed on ``c_k+1 = c_k + dt u_c,k`` as
a stage constraint); ``|alpha| <= alpha_max``,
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

from lab.control.mpc.config import I_V, N_REST, NB, NB_U, NXB, MpcConfig, ParamLayout

_SLACK_QUADRATIC = 1.0  # 1/(Nm^2 s): quadratic weight on the torque slack (strict convexity)


@dataclass(frozen=True)
class ArmProblem:
    """What the transcription needs of one arm configuration: sizes (``n`` joints, ``nx``
    states, ``nu`` inputs, ``K`` intervals of ``dt``, ``nw`` plan variables, ``n_slack``
    torque slacks), the parameter vector's ``layout``, the torque-bounded joints and their bounds
    (Nm), the end-effector and inverse-dynamics functions, and the plan's variable bounds
    for a mobile (True) and a pinned (False) base."""

    config: MpcConfig
    n: int
    nx: int
    nu: int
    K: int
    dt: float
    nw: int
    layout: ParamLayout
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


class _Params:
    """The blocks of the parameter vector ``p`` as CasADi expressions (``ParamLayout``)."""

    def __init__(self, prob: ArmProblem, p: Any) -> None:
        L, K = prob.layout, prob.K
        self.p = p
        self.x0 = p[L.x0]
        self.target = ca.reshape(p[L.target], 3, K + 1)  # column k: node k's target
        self.q_nom = p[L.q_nom]
        self.k1, self.k2, self.k3, _, self.k_v, self.k_w = (
            p[i] for i in range(L.base.start, L.base.stop)
        )
        # column k: the rest pose (p_z, r_x, r_y) and the sway still to come (dx, dy, dyaw)
        self.rest = ca.reshape(p[L.rest], N_REST, K + 1)
        self.anchor, self.w_anchor = p[L.anchor], p[L.anchor_w]
        self.w_alpha = p[L.alpha]  # the arm's acceleration weight on a base that may walk
        self.w_ee, self.w_omega = p[L.track.start], p[L.track.start + 1]  # and its tracking
        self.load = p[L.load]  # the known load in the hand (kg)


class _Stages:
    """The solver's variables ``z`` split into stages (``Xq[k]``, ``Uq[k]``), and ``sel``,
    the full-layout index ``w = [x_0, u_0, x_1, ...]`` of each entry of ``z``."""

    def __init__(self, prob: ArmProblem, mobile: bool) -> None:
        n, K, nx, nu = prob.n, prob.K, prob.nx, prob.nu
        # base states [p_x, p_y, yaw, v_x, v_y, w_z, c_x, c_y, c_wz], inputs the c rates
        self.nbx, self.nbu = (9, 3) if mobile else (0, 0)
        self.nxq, self.nuq = nxq, nuq = self.nbx + 2 * n, self.nbu + n + prob.n_slack
        self.nz = nz = (K + 1) * nxq + K * nuq
        self.z = z = ca.SX.sym("z", nz)
        self.Xq = [z[k * (nxq + nuq) : k * (nxq + nuq) + nxq] for k in range(K + 1)]
        self.Uq = [z[k * (nxq + nuq) + nxq : (k + 1) * (nxq + nuq)] for k in range(K)]
        stride = nx + nu
        self.x_idx = ([0, 1, 5, *range(I_V, NXB)] if mobile else []) + list(range(NXB, nx))
        u_idx = ([0, 1, 2] if mobile else []) + list(range(NB_U, nu))
        self.sel: list[int] = []
        for k in range(K + 1):
            self.sel += [k * stride + i for i in self.x_idx]
            if k < K:
                self.sel += [k * stride + nx + i for i in u_idx]

    def stage(self, k: int) -> int:
        """The index in ``z`` of stage ``k``'s first state."""
        return k * (self.nxq + self.nuq)


def _plan(prob: ArmProblem, mobile: bool, P: _Params, V: _Stages) -> tuple[list, list]:
    """The plan in the full layout (expressions of ``z`` and ``p``) and the base pose under
    the arm at each node: height, roll and pitch relax from ``x_0`` to the rest pose with
    the base model's rates; the smooth base is the solver's, the arm's adds the sway."""
    K, dt, x0, rest = prob.K, prob.dt, P.x0, P.rest
    full: list[Any] = []
    base: list[Any] = []
    for k in range(K + 1):
        pz = rest[0, k] + (x0[2] - rest[0, 0]) * ca.exp(-P.k1 * dt * k)
        rx = rest[1, k] + (x0[3] - rest[1, 0]) * ca.exp(-P.k2 * dt * k)
        ry = rest[2, k] + (x0[4] - rest[2, 0]) * ca.exp(-P.k3 * dt * k)
        Xk = V.Xq[k]
        px, py, yaw = (Xk[0], Xk[1], Xk[2]) if mobile else (x0[0], x0[1], x0[5])
        base.append(ca.vertcat(px + rest[3, k], py + rest[4, k], pz, rx, ry, yaw + rest[5, k]))
        smooth = ca.vertcat(px, py, pz, rx, ry, yaw)
        full += [smooth, Xk[3:9] if mobile else ca.DM.zeros(NXB - NB), Xk[V.nbx :]]
        if k < K:
            full += [V.Uq[k][0 : V.nbu] if mobile else ca.DM.zeros(NB_U), V.Uq[k][V.nbu :]]
    return full, base


def _gap(prob: ArmProblem, mobile: bool, P: _Params, V: _Stages, k: int) -> list[Any]:
    """Interval ``k``'s continuity: the joints under constant acceleration, and for a
    mobile base the lagged command model moved along the mid-interval heading."""
    n, dt, nbx, nbu = prob.n, prob.dt, V.nbx, V.nbu
    x, u, xn = V.Xq[k], V.Uq[k], V.Xq[k + 1]
    th, om, al = x[nbx : nbx + n], x[nbx + n :], u[nbu : nbu + n]
    gap = [th + dt * om + 0.5 * dt * dt * al - xn[nbx : nbx + n], om + dt * al - xn[nbx + n :]]
    if not mobile:
        return gap
    vel, cmd, rate = x[3:6], x[6:9], u[0:3]
    cmd_n, vel_n, moved = lagged_command_step(vel, cmd, rate, ca.vertcat(P.k_v, P.k_v, P.k_w), dt)
    yaw_mid = x[2] + 0.5 * moved[2]
    c, s = ca.cos(yaw_mid), ca.sin(yaw_mid)
    return [
        x[0] + (c * moved[0] - s * moved[1]) - xn[0],
        x[1] + (s * moved[0] + c * moved[1]) - xn[1],
        x[2] + moved[2] - xn[2],
        vel_n - xn[3:6],
        cmd_n - xn[6:9],
        *gap,
    ]


class _Constraints:
    """The constraint rows: ``g`` holds each expression once, ``rows`` maps each bound
    pair (``lbg``, ``ubg``) to its row of ``g`` (a torque row is bounded twice, above
    and below), ``slack`` adds the torque slack to a bounded row, and ``jac`` holds the
    torque rows' Jacobian entries when their values are inputs."""

    def __init__(self) -> None:
        self.g: list[Any] = []
        self.rows: list[int] = []
        self.lbg: list[float] = []
        self.ubg: list[float] = []
        self.slack: list[tuple[int, int, float]] = []  # (bound pair, z index, coefficient)
        self.jac: tuple[list[int], list[int], list[Any]] = ([], [], [])

    def add(self, exprs: list[Any], lo: list[float], hi: list[float]) -> None:
        for e in exprs:
            for i in range(e.shape[0]):
                self.rows.append(len(self.g))
                self.g.append(e[i])
        self.lbg.extend(lo)
        self.ubg.extend(hi)

    def bounded_twice(self, first: int, tau_max: np.ndarray, i_s: int) -> None:
        """The ``len(tau_max)`` rows from ``first`` bounded by ``tau - s <= tau_max`` and
        ``tau + s >= -tau_max``, with the slack ``s = z[i_s]``."""
        nt = len(tau_max)
        self.rows.extend(first + i for i in range(nt))
        self.lbg.extend(-tau_max)
        self.ubg.extend([np.inf] * nt)
        c0 = len(self.lbg) - 2 * nt
        self.slack += [(c0 + i, i_s, -1.0) for i in range(nt)]
        self.slack += [(c0 + nt + i, i_s, 1.0) for i in range(nt)]


def _torque_rows(prob: ArmProblem, V: _Stages, C: _Constraints, base_k: Any, k: int,
                 tau_in: Any, jac_in: Any, load: Any) -> None:  # fmt: skip
    """Interval ``k``'s torque bound on the torque-bounded joints: the arm's inverse
    dynamics on the base's roll and pitch with ``load`` in the hand, or the input symbols
    ``tau_in`` (and their Jacobian ``jac_in``) for the RTI's QP."""
    n, nbx, nbu, nxq = prob.n, V.nbx, V.nbu, V.nxq
    jt, nt = prob.tau_joints, len(prob.tau_joints)
    x, u = V.Xq[k], V.Uq[k]
    th, om, al = x[nbx : nbx + n], x[nbx + n :], u[nbu : nbu + n]
    first = len(C.g)
    if tau_in is not None:
        tau = tau_in[:, k]
        i_x, i_u = V.stage(k) + nbx, V.stage(k) + nxq + nbu
        cols = [*range(i_x, i_x + 2 * n), *range(i_u, i_u + n)]
        for i in range(nt):
            for c, col in enumerate(cols):
                C.jac[0].append(first + i)
                C.jac[1].append(col)
                C.jac[2].append(jac_in[i, k * 3 * n + c])
    else:
        tau = prob.arm_rnea(base_k[3:5], th, om, al, load)[jt.tolist()]
    C.add([tau], [-np.inf] * nt, list(prob.tau_max[jt]))
    C.bounded_twice(first, prob.tau_max[jt], V.stage(k) + nxq + nbu + n)


def _node_costs(prob: ArmProblem, mobile: bool, P: _Params, V: _Stages, base: list) -> list:
    """The residuals of nodes 1..K: the end-effector on the target (the terminal node
    weighted more), the posture, the joint speeds and, for a mobile base, the command
    and the distance from the station-keeping anchor."""
    W, n, K, dt, nbx = prob.config.weights, prob.n, prob.K, prob.dt, V.nbx
    res: list[Any] = []
    for k in range(1, K + 1):
        x = V.Xq[k]
        ee = prob.ee_world(base[k], x[nbx : nbx + n])
        # a base that may walk: the tick's weights (``ParamLayout.track``); a pinned one:
        # the standing base's
        run_ee, run_om = (P.w_ee, P.w_omega) if mobile else (W.ee_station, W.omega_station)
        w_ee = run_ee * dt + (W.ee_terminal if k == K else 0.0)
        w_om = run_om * dt + (W.omega_terminal if k == K else 0.0)
        res.append(ca.sqrt(w_ee) * (ee - P.target[:, k]))
        res.append(math.sqrt(W.q_dev * dt) * (x[nbx : nbx + n] - P.q_nom))
        res.append(ca.sqrt(w_om) * x[nbx + n :])
        if mobile:  # the command itself: the base moves when the arm alone falls short
            res.append(math.sqrt(W.v_xy * dt) * x[6:8])
            res.append(math.sqrt(W.w_z * dt) * x[8])
            res.append(ca.sqrt(P.w_anchor[0] * dt) * (x[0:2] - P.anchor[0:2]))
            res.append(ca.sqrt(P.w_anchor[1] * dt) * (x[2] - P.anchor[2]))
    return res


def transcribe(prob: ArmProblem, mobile: bool, p: Any, torque_inputs: bool = False) -> Ocp:
    """The OCP in the variables the solver sees. The base height, roll and pitch follow
    from ``x_0`` in closed form (no input moves them), so they are parameters, not QP
    states; with a welded base (``mobile`` False) the whole base pose is.

    ``torque_inputs``: the torque rows' values and Jacobians are the symbols
    ``ocp.torque_in`` (filled by ``solvers.tau_jac_map`` from ``ocp.torque_args``)
    instead of the RNEA expressions, so ``jac_g`` is only valid for the RTI's QP."""
    cfg, W, n, K, dt, n_s = prob.config, prob.config.weights, prob.n, prob.K, prob.dt, prob.n_slack
    P, V = _Params(prob, p), _Stages(prob, mobile)
    full, base = _plan(prob, mobile, P, V)
    C, res, lin = _Constraints(), [], np.zeros(V.nz)  # lin: the slack's L1 penalty
    nt = len(prob.tau_joints)
    split = torque_inputs and n_s > 0
    tau_in = ca.SX.sym("tau", nt, K) if split else None
    jac_in = ca.SX.sym("tau_jac", nt, 3 * n * K) if split else None
    tau_args: list[list[Any]] = [[], [], [], [], []]  # roll/pitch, q, qd, qdd, load per node
    ncon = [0] * (K + 1)
    for k in range(K):
        n_before = len(C.lbg)
        x, u = V.Xq[k], V.Uq[k]
        al = u[V.nbu : V.nbu + n]
        C.add(_gap(prob, mobile, P, V, k), [0.0] * V.nxq, [0.0] * V.nxq)  # gap_k
        if mobile:  # con_k: the command's ellipse at c_k+1 = c_k + dt c_k' (quadratic)
            c_next = x[6:9] + dt * u[0:3]
            turn = (cfg.v_max**2 - cfg.v_max_turning**2) / cfg.w_z_max**2
            speed2 = c_next[0] ** 2 + c_next[1] ** 2 + turn * c_next[2] ** 2
            C.add([speed2], [-np.inf], [cfg.v_max**2])
            res.append(math.sqrt(W.cmd_rate_xy * dt) * u[0:2])
            res.append(math.sqrt(W.cmd_rate_wz * dt) * u[2])
        if n_s:  # con_k: tau - s <= tau_max, tau + s >= -tau_max (s_k >= 0)
            i_s = V.stage(k) + V.nxq + V.nbu + n
            node = (base[k][3:5], x[V.nbx : V.nbx + n], x[V.nbx + n :], al, P.load)
            for lst, e in zip(tau_args, node, strict=True):
                lst.append(e)
            _torque_rows(prob, V, C, base[k], k, tau_in, jac_in, P.load)
            lin[i_s] = cfg.torque_penalty * dt
            res.append(math.sqrt(_SLACK_QUADRATIC * dt) * V.z[i_s])
        if mobile:  # the walking base's weight, or the held base's (station keeping)
            res.append(ca.sqrt(P.w_alpha * dt) * al)
        else:
            res.append(math.sqrt(W.alpha * dt) * al)
        ncon[k] = len(C.lbg) - n_before - V.nxq
    res += _node_costs(prob, mobile, P, V, base)
    return _assemble(prob, mobile, V, C, res, lin, full, ncon, (tau_in, jac_in), tau_args, P)


def _assemble(prob: ArmProblem, mobile: bool, V: _Stages, C: _Constraints, res: list,
              lin: np.ndarray, full: list, ncon: list[int], torque_in: tuple, tau_args: list,
              P: _Params) -> Ocp:  # fmt: skip
    """The ``Ocp`` of the rows and residuals: ``g = R g_core + S z``, where ``R`` repeats
    the torque rows and ``S`` adds the slack."""
    z, nz = V.z, V.nz
    lbw, ubw = prob.bounds[mobile]
    g_core = ca.vertcat(*C.g)
    nc = len(C.rows)
    R = ca.DM.triplet(list(range(nc)), C.rows, ca.DM.ones(nc), nc, len(C.g))
    ci, zi, cv = zip(*C.slack, strict=True) if C.slack else ((), (), ())
    S = ca.DM.triplet(list(ci), list(zi), ca.DM(list(cv)), nc, nz)
    J_core = ca.jacobian(g_core, z)
    if C.jac[2]:
        J_core = J_core + ca.SX.triplet(C.jac[0], C.jac[1], ca.vertcat(*C.jac[2]), len(C.g), nz)
    sel = np.array(V.sel)
    return Ocp(
        z=z,
        p=P.p,
        r=ca.vertcat(*res),
        g=R @ g_core + S @ z,
        jac_g=R @ J_core + S,
        lbg=np.array(C.lbg),
        ubg=np.array(C.ubg),
        lbz=lbw[sel],
        ubz=ubw[sel],
        lin=lin,
        w_full=ca.vertcat(*full),
        sel=sel,
        x0_q=P.x0[V.x_idx],
        nxq=V.nxq,
        nuq=V.nuq,
        ncon=ncon,
        torque_in=torque_in if torque_in[0] is not None else None,
        torque_args=[ca.horzcat(*a) for a in tau_args] if prob.n_slack else None,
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
