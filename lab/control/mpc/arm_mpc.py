"""``ArmMpc``: the floating-base arm MPC of paper Sec. III-B for one arm configuration,
solved by real-time iteration (``ocp`` states the problem, ``solvers`` the solvers).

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

import math
import time
from typing import Any

import casadi as ca
import numpy as np

from lab.control.mpc.base_motion import BaseMotion
from lab.control.mpc.config import (
    I_C,
    I_V,
    N_ANCHOR_PARAMS,
    N_BASE_PARAMS,
    N_REST,
    NB,
    NB_U,
    NXB,
    BaseModelParams,
    MpcConfig,
    MpcResult,
    MpcStatus,
)  # fmt: skip
from lab.control.mpc.gait_offset import GaitOffset
from lab.control.mpc.ocp import ArmProblem, shift_expr, transcribe
from lab.control.mpc.reseed import Reseed
from lab.control.mpc.solvers import IpoptSolver, RtiSolver, ipopt_parts, rti_parts, tau_jac_map
from lab.control.mpc.station import StationKeeping
from lab.control.workspace import Workspace
from lab.dynamics.arm_rnea import arm_inverse_dynamics_function
from lab.robot.arm import require_arm
from lab.robot.casadi_kinematics import arm_fk_function, ee_world_function
from lab.robot.description import RobotDescription
from lab.robot.pinocchio_model import build_pinocchio
from lab.robot.spatial import rpy_to_matrix

RESEED_BASIN_RAD = 0.5  # a re-seed posture this far from the plan's (any joint) is another basin
STILL_TARGET_M = 1e-3  # m, the target's spread over the horizon below which it stands still


class ArmMpc:
    """The arm MPC for one arm configuration: build once, call ``step`` every tick.

    ``step(base_pose, q, qd, target_w, t)`` takes the measured base pose (6,) (world,
    ``[p, roll, pitch, yaw]``), arm joint positions and velocities (n,), and the target: a
    point (3,) or a trajectory (K+1, 3) sampled at ``mpc.time_grid(t)`` (world frame), and
    returns an ``MpcResult``. It never raises, and the plan it returns is finite.

    ``measure_cpu_time`` (default False) fills ``MpcResult.cpu_time_s`` from the thread's
    CPU clock; otherwise it is NaN. On virtual machines the first read of that clock after
    a burst of computation can cost a few hundred microseconds (measured here: 210-400 us
    against 0.7 us for ``perf_counter``), a tenth of a tick, so only benchmarks read it.
    """

    measure_cpu_time: bool = False

    def __init__(
        self,
        desc: RobotDescription,
        config: MpcConfig | None = None,
        base_params: BaseModelParams | None = None,
    ) -> None:
        arm = require_arm(desc, "to plan for")
        self.desc = desc
        self.config = cfg = config or MpcConfig()
        self.base_params = base_params or BaseModelParams.load()
        self.mobile_base = cfg.mobile_base
        self.n = len(arm.joints)
        self.nx = NXB + 2 * self.n
        self.K = cfg.nodes
        self.dt = cfg.dt
        self.t_grid = np.arange(self.K + 1) * self.dt  # (K+1,)
        pin_model = build_pinocchio(desc)
        self.ee_world = ee_world_function(desc, pin_model)
        self.arm_fk = arm_fk_function(desc, pin_model)
        self.workspace = Workspace.of(desc, self.arm_fk)
        joints = {j.name: j for j in desc.joints()}
        limits = np.array([(joints[j].lower, joints[j].upper) for j in arm.joints])
        self.q_lower, self.q_upper = limits[:, 0].copy(), limits[:, 1].copy()
        self.q_lower_mpc = self.q_lower + cfg.limit_margin
        self.q_upper_mpc = self.q_upper - cfg.limit_margin
        self.q_nominal = np.array(arm.rest_q, dtype=float)
        effort = np.array([joints[j].effort for j in arm.joints], dtype=float)
        self.tau_max = cfg.torque_margin * effort  # (n,) Nm, the planned-torque bound
        self.arm_rnea = arm_inverse_dynamics_function(desc, pin_model)
        self.tau_joints = self._torque_bounded_joints() if cfg.torque_limit else np.zeros(0, int)
        self.n_slack = 1 if len(self.tau_joints) else 0  # torque-bound slack, the last input
        self.nu = NB_U + self.n + self.n_slack
        self._build()
        self._pvec = np.zeros(self._np)  # parameter vector, filled in place each tick
        self.motion = BaseMotion(cfg.base_rest_tau_s)  # the base's rest pose and gait ripple
        self.gait_offset = GaitOffset(gain=cfg.gait_offset_gain)  # the gait's residual error
        self.station = StationKeeping(self.workspace, cfg.settle_command, cfg.anchor_short_m)
        self.reseed = Reseed(cfg.reseed_short_m, cfg.reseed_after_s, cfg.reseed_cooldown_s,
                             cfg.reseed_reach_m)  # fmt: skip
        self._ik: Any = None  # lab.control.ik.ArmIk, built on the first re-seed
        self.reset()

    # -- construction ---------------------------------------------------------------------
    def _torque_bounded_joints(self) -> np.ndarray:
        """Indices of the joints whose torque bound can matter: those whose largest
        inverse-dynamics torque over sampled extreme states (positions uniform in the
        limits, |omega| in [omega_max / 2, omega_max], |alpha| = alpha_max, roll and pitch
        within +-0.4 rad) reaches half the bound. For the others (e.g. FA_ROT, under 2 Nm) the
        bound is left out of the QP."""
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
        # base model and rest pose (N_BASE_PARAMS,), station-keeping anchor (N_ANCHOR_PARAMS,).
        self._o_base = nx + 3 * (K + 1) + n
        self._o_anchor = self._o_base + N_BASE_PARAMS + N_REST * (K + 1)
        self._np = n_p = self._o_anchor + N_ANCHOR_PARAMS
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

        self.problem = prob = ArmProblem(
            config=cfg, n=n, nx=nx, nu=nu, K=K, dt=self.dt, nw=nw, n_p=n_p,
            n_slack=self.n_slack, tau_joints=self.tau_joints, tau_max=self.tau_max,
            ee_world=self.ee_world, arm_rnea=self.arm_rnea, bounds=self._bounds,
        )  # fmt: skip
        self.torque_compiled = False
        rti = cfg.solver == "rti"
        ocps = {m: transcribe(prob, m, p, torque_inputs=rti) for m in (False, True)}
        if rti:
            tau_map = None
            if self.n_slack:
                tau_map, self.torque_compiled = tau_jac_map(prob)
            parts = {m: rti_parts(prob, o) for m, o in ocps.items()}
            self.solver: Any = RtiSolver(parts, tau_map, nw, n_p, cfg.compile_qp)
        else:
            wp, sh = ca.SX.sym("w_prev", nw), ca.SX.sym("shift_s")
            shift = ca.Function("shift", [wp, sh], [shift_expr(prob, wp, sh)])
            self.solver = IpoptSolver({m: ipopt_parts(prob, o) for m, o in ocps.items()}, shift)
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

    # -- state ----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the previous plan (the next ``step`` starts from a resting guess)."""
        self._w_prev: np.ndarray | None = None
        self._t_prev: float | None = None
        self._target_prev: np.ndarray | None = None
        self.motion.reset()
        self.gait_offset.reset()
        self.station.reset()
        self.reseed.reset()
        self._short_m = 0.0  # how far the last plan's end stops short of its target (m)
        self._sway = np.zeros((self.K + 1, 3))  # the last tick's sway ahead (``base_sway``)

    @property
    def anchor(self) -> np.ndarray | None:
        """(3,) the station-keeping anchor ``[x, y, yaw]`` of the last tick, or None."""
        return self.station.anchor

    @property
    def base_rest(self) -> np.ndarray:
        """(K+1, 3) the pose ``[p_z, roll, pitch]`` the last plan's base model relaxes to at
        each node (``MpcConfig.base_rest``)."""
        if self.config.base_rest == "nominal":
            return np.tile([self.base_params.h_des, 0.0, 0.0], (self.K + 1, 1))
        return self.motion.forecast(self.t_grid)

    @property
    def base_sway(self) -> np.ndarray:
        """(K+1, 3) the gait's sway ``(dx, dy, dyaw)`` (world) still to come at each node,
        under the end-effector of the last plan (``base_motion``); zeros with
        ``base_rest="nominal"``."""
        if self.config.base_rest == "nominal":
            return np.zeros((self.K + 1, 3))
        return self.motion.sway_ahead(self.t_grid)

    def time_grid(self, t: float) -> np.ndarray:
        """Absolute times (K+1,) at which ``step(..., t)`` expects the target trajectory."""
        return t + self.t_grid

    def warm_start(
        self, base_pose: np.ndarray, q: np.ndarray, q_goal: np.ndarray, keep_base: bool = False
    ) -> None:
        """Seed the next solve with a rest-to-rest minimum-jerk joint path from ``q`` to
        ``q_goal`` (e.g. the IK solution of the target, ``lab.control.ik``), no faster
        than the joints' speed bound allows. The base's
        part of the guess is a base at rest at ``base_pose``, or with ``keep_base`` (and a
        previous plan) that plan's, so a walking base keeps walking."""
        b = np.asarray(base_pose, dtype=float).ravel()
        q = np.asarray(q, dtype=float).ravel()
        q_goal = np.asarray(q_goal, dtype=float).ravel()
        if b.shape != (NB,) or q.shape != (self.n,) or q_goal.shape != (self.n,):
            return
        if not (np.all(np.isfinite(b)) and np.all(np.isfinite(q)) and np.all(np.isfinite(q_goal))):
            return
        dq = np.clip(q_goal, self.q_lower_mpc, self.q_upper_mpc) - q
        # The path's duration: the horizon, or longer where its peak joint speed
        # (15/8 |dq| / T) would pass 90 % of omega_max; the guess is its first part then.
        T = max(
            float(self.t_grid[-1]), 1.875 * float(np.abs(dq).max()) / (0.9 * self.config.omega_max)
        )
        s = (self.t_grid / T)[:, None]
        prev = self._w_prev if keep_base else None
        keep = prev is not None
        X, U = self._split(prev.copy() if prev is not None else self._resting(b, q))
        X[:, NXB : NXB + self.n] = q + (10 * s**3 - 15 * s**4 + 6 * s**5) * dq
        X[:, NXB + self.n :] = (30 * s**2 - 60 * s**3 + 30 * s**4) / T * dq
        acc = (60 * s - 180 * s**2 + 120 * s**3) / T**2 * dq
        U[:, NB_U : NB_U + self.n] = np.clip(
            acc[:-1], -self.config.alpha_max, self.config.alpha_max
        )
        self._w_prev = self._join(X, U)
        if not keep:
            self._t_prev = None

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
        gait_phase: float | None = None,
    ) -> MpcResult:
        """One MPC tick (see the class doc). ``t`` is the absolute time (s); when None the
        tick is one node after the previous one. ``base_twist`` (3,): the measured base
        velocity ``(v_x, v_y, w_z)`` in the heading frame (None: the previous plan's
        prediction). ``command`` (3,): the base command the policy is following now, when
        it is not this MPC's (a manual override); None continues the previous plan's
        command, so the command is continuous from tick to tick. ``gait_phase`` (rad): the
        locomotion policy's gait phase now (its first leg's), which clocks the base's gait
        ripple (``base_motion``); None without a gait."""
        t_start = (time.perf_counter(), time.thread_time() if self.measure_cpu_time else math.nan)
        try:
            return self._step(
                base_pose, q, qd, target_w, t, t_start, base_twist, command, gait_phase
            )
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
        gait_phase: float | None = None,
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
        pvec = self._fill_params(b, q_c, qd_c, target, target_err, t_now, base_twist,
                                 command, gait_phase, mobile)  # fmt: skip
        target = self._aim(b, q_c, target, pvec, mobile)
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
        X = w[self.K * (nx + self.nu) :]  # the last node's state
        ee_K = np.asarray(self.ee_world(X[0:NB], X[NXB : NXB + n])).ravel()
        self._short_m = float(np.linalg.norm(ee_K - target[-1]))
        if self.config.reseed and self.reseed.due(t_now, self._short_m):
            if self._reseed(b, q_c, X[0:NB], X[NXB : NXB + n], target[-1]):
                self.reseed.fired(t_now)
                notes.append("re-seeded from the inverse kinematics")
        res = self._result(w, t_now, target, target_err, t_start, status, "; ".join(notes))
        return res

    def _reseed(
        self,
        b: np.ndarray,
        q: np.ndarray,
        base_end: np.ndarray,
        q_end: np.ndarray,
        target_end: np.ndarray,
    ) -> bool:
        """Seed the next tick with a joint path to the posture that reaches ``target_end``
        from the plan's final base pose ``base_end`` (``reseed`` module), if the inverse
        kinematics finds one within ``reseed_reach_m`` in another basin than the plan's
        final posture ``q_end`` (a joint more than ``RESEED_BASIN_RAD`` away; in the same
        basin the plan is held back by its torque bound, not stuck) and that the arm can
        hold within its torque bound; whether it did."""
        if self._ik is None:
            from lab.control.ik import ArmIk

            self._ik = ArmIk(self.desc)
        sol = self._ik.solve(target_end, base_end)  # from the rest posture, not from q
        if not sol.distance_m <= self.config.reseed_reach_m:
            return False
        if not np.max(np.abs(sol.q - q_end)) > RESEED_BASIN_RAD:
            return False
        z = np.zeros(self.n)
        tau = np.asarray(self.arm_rnea(base_end[3:5], sol.q, z, z)).ravel()
        if np.any(np.abs(tau) > self.tau_max):  # the arm could not hold it there
            return False
        self.warm_start(b, q, sol.q, keep_base=True)
        return True

    def _fill_params(
        self,
        b: np.ndarray,
        q_c: np.ndarray,
        qd_c: np.ndarray,
        target: np.ndarray,
        target_err: float,
        t_now: float,
        base_twist: Any,
        command: Any,
        gait_phase: float | None,
        mobile: bool,
    ) -> np.ndarray:
        """The tick's parameter vector (``config`` module: its layout), filled in place."""
        n, nx, W = self.n, self.nx, self.config.weights
        pvec = self._pvec
        pvec[0:NB] = b
        phase = gait_phase if self.config.gait_ripple else None
        # the sway is learned and forecast while the base stands (held, or pinned)
        standing = self.config.gait_sway and (not mobile or self.station.anchor is not None)
        self.motion.update(t_now, b[2:5], phase, planar=b[[0, 1, 5]] if standing else None)
        v0, pvec[I_C:NXB] = self._base_motion(t_now, base_twist, command)
        if standing and self._vector3(base_twist) is not None:  # the smooth motion
            v0 = v0 - self.motion.sway_rate()
        pvec[I_V:I_C] = v0
        pvec[NXB : NXB + n] = q_c
        pvec[NXB + n : nx] = qd_c
        pvec[nx : nx + target.size] = target.ravel()
        pvec[nx + target.size : nx + target.size + n] = self.q_nominal
        o = self._o_base
        pvec[o : o + N_BASE_PARAMS] = self.base_params.as_array()
        self._sway = self.base_sway if standing else np.zeros((self.K + 1, 3))
        pvec[o + N_BASE_PARAMS : self._o_anchor] = np.hstack([self.base_rest, self._sway]).ravel()
        o = self._o_anchor
        may_walk = self.config.station_keeping and mobile
        reach0 = target[0] if target_err < 1e-3 else None  # None: clamped, out of reach
        anchor = self.station.update(b, reach0, pvec[I_C:NXB], self._short_m, may_walk)
        if anchor is None:
            pvec[o : o + 5] = 0.0
            pvec[o + 5] = W.alpha_walking
        else:
            pvec[o : o + 3] = anchor
            pvec[o + 3], pvec[o + 4], pvec[o + 5] = W.anchor_xy, W.anchor_yaw, W.alpha_station
        return pvec

    def _aim(
        self, b: np.ndarray, q: np.ndarray, target: np.ndarray, pvec: np.ndarray, mobile: bool
    ) -> np.ndarray:
        """The target (K+1, 3) the plan aims at, written into ``pvec``: ``target`` less the
        gait offset (``gait_offset``) while a gait clock runs, the base stands (held at
        its anchor, or pinned) and the target stands still (within ``STILL_TARGET_M``
        over the horizon), after learning the measured error at the clock's phase;
        ``target`` itself otherwise."""
        phase = self.motion.phase
        if not self.config.gait_offset or phase is None:
            return target
        if mobile and self.station.anchor is None:  # walking: another gait, not learned
            return target
        if np.ptp(target, axis=0).max() > STILL_TARGET_M:  # a moving target's lag is not
            return target  # the gait's
        c, s = math.cos(b[5]), math.sin(b[5])
        e = np.asarray(self.ee_world(b, q)).ravel() - target[0]
        self.gait_offset.learn(phase, np.array([c * e[0] + s * e[1], -s * e[0] + c * e[1], e[2]]))
        ahead = phase + self.motion.omega * self.t_grid
        aim = target - self.gait_offset.offset_w(ahead, b[5])
        pvec[self.nx : self.nx + aim.size] = aim.ravel()
        return aim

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
        point = self._prepare_point(b, target_w)
        if point is not None:
            return point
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

    def _prepare_point(self, b: np.ndarray, target_w: Any) -> tuple[np.ndarray, float, bool] | None:
        """``_prepare_target`` of one finite point held over the horizon (the usual
        tick: a dragged gizmo), in plain floats; None for anything else (then the array
        path runs). The same steps: lift above the ground, into the base frame
        ``p_b = R^T (p - b)``, ``Workspace.clamp_point``, back ``b + R p_b``."""
        if (
            not isinstance(target_w, np.ndarray)
            or target_w.shape != (3,)
            or target_w.dtype.kind not in "fiu"
        ):
            return None
        px, py, pz = (float(v) for v in target_w)
        if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)):
            return None
        bx, by, bz, roll, pitch, yaw = (float(v) for v in b)
        lz = max(pz, bz - self.base_params.h_des + self.config.ground_clearance)
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        cy, sy = math.cos(yaw), math.sin(yaw)
        R = (
            (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
            (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
            (-sp, cp * sr, cp * cr),
        )  # rpy_to_matrix
        d = (px - bx, py - by, lz - bz)
        p_b = [d[0] * R[0][j] + d[1] * R[1][j] + d[2] * R[2][j] for j in range(3)]
        extra = self.config.v_max * self.config.horizon_s if self.mobile_base else 0.0
        c = self.workspace.clamp_point(p_b[0], p_b[1], p_b[2], extra)
        out = [
            base + R[i][0] * c[0] + R[i][1] * c[1] + R[i][2] * c[2]
            for i, base in enumerate((bx, by, bz))
        ]
        moved = max(abs(out[0] - px), abs(out[1] - py), abs(out[2] - pz))
        err = math.hypot(out[0] - px, out[1] - py, out[2] - pz)
        return np.tile(np.array(out), (self.K + 1, 1)), err, moved > 1e-9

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
            base_pose=self._swaying(X[:, 0:NB]),
            base_cmd=cmd,
            base_vel=X[:, I_V:I_C].copy(),
            base_cmd_plan=X[:, I_C:NXB].copy(),
            base_cmd_rate=U[:, 0:NB_U].copy(),
            target_w=target.copy(),
            target_error_m=target_err,
            solve_time_s=time.perf_counter() - t_start[0],
            cpu_time_s=time.thread_time() - t_start[1] if self.measure_cpu_time else math.nan,
            status=status,
            message=message,
            anchor=None if self.station.anchor is None else self.station.anchor.copy(),
            ee_fn=self._ee_of_plan,
            tau_fn=self._tau_of_plan,
        )

    def _swaying(self, pose: np.ndarray) -> np.ndarray:
        """The plan's smooth base poses (K+1, 6) with the tick's sway added (``ocp``)."""
        out = pose.copy()
        out[:, [0, 1, 5]] += self._sway
        return out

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
        return res
