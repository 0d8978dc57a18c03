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
    NB,
    NB_U,
    NXB,
    BaseModelParams,
    MpcConfig,
    MpcResult,
    MpcStatus,
    ParamLayout,
)
from lab.control.mpc.gait_offset import GaitOffset
from lab.control.mpc.ocp import ArmProblem
from lab.control.mpc.plan import PlanLayout, clamp_command, clamp_joint_state, finite3, tick_time
from lab.control.mpc.problem import build_solver, plan_bounds, plan_functions, torque_bounded_joints
from lab.control.mpc.reseed import Reseed, Transit, min_jerk_path, reseed_posture
from lab.control.mpc.station import StationKeeping, standoff
from lab.control.mpc.targets import point_at_t0, prepare_target
from lab.control.workspace import Workspace
from lab.dynamics.arm_rnea import arm_inverse_dynamics_function
from lab.robot.arm import require_arm
from lab.robot.casadi_kinematics import arm_fk_function, ee_world_function
from lab.robot.description import RobotDescription
from lab.robot.hand_load import check_load_kg
from lab.robot.pinocchio_model import build_pinocchio

STILL_TARGET_M = 1e-3  # m, the target's spread over the horizon below which it stands still


class ArmMpc:
    """The arm MPC for one arm configuration: build once, call ``step`` every tick.

    ``step(base_pose, q, qd, target_w, t)`` takes the measured base pose (6,) (world,
    ``[p, roll, pitch, yaw]``), arm joint positions and velocities (n,), and the target: a
    point (3,) or a trajectory (K+1, 3) sampled at ``mpc.time_grid(t)`` (world frame), and
    returns an ``MpcResult``. It never raises, and the plan it returns is finite.

    ``measure_cpu_time`` (default False) fills ``MpcResult.cpu_time_s`` from the thread's
    CPU clock; otherwise it is NaN: on virtual machines the first read of that clock after
    a burst of computation can cost a tenth of a tick, so only benchmarks read it.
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
        self.payload_kg = 0.0  # the known load in the hand, in the torque bound (set_payload)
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
        self.tau_joints = (
            torque_bounded_joints(self.arm_rnea, self.q_lower, self.q_upper, self.tau_max, cfg)
            if cfg.torque_limit
            else np.zeros(0, int)
        )
        self.n_slack = 1 if len(self.tau_joints) else 0  # torque-bound slack, the last input
        self.nu = NB_U + self.n + self.n_slack
        self._build()
        self._pvec = np.zeros(self._np)  # parameter vector, filled in place each tick
        self.motion = BaseMotion(cfg.base_rest_tau_s)  # the base's rest pose and gait ripple
        self.gait_offset = GaitOffset(gain=cfg.gait_offset_gain)  # the gait's residual error
        self.station = StationKeeping(self.workspace, cfg.settle_command, cfg.anchor_short_m)
        self.reseed = Reseed(cfg.reseed_short_m, cfg.reseed_after_s, cfg.reseed_cooldown_s,
                             cfg.reseed_reach_m)  # fmt: skip
        self.transit = Transit()  # a re-seed's joint path, followed to its end
        self._ik: Any = None  # lab.control.ik.ArmIk, built on the first re-seed
        self.reset()

    def _build(self) -> None:
        cfg, K, n, nx, nu = self.config, self.K, self.n, self.nx, self.nu
        self._nw = nw = (K + 1) * nx + K * nu
        self.plan_layout = PlanLayout(K, n, nx, nu, self.dt, self.q_lower_mpc, self.q_upper_mpc)
        self.layout = ParamLayout(nx=nx, n=n, K=K)  # the parameter vector's blocks
        self._np = n_p = self.layout.size
        p = ca.SX.sym("p", n_p)

        self._bounds = plan_bounds(cfg, n, nx, nu, K, self.q_lower_mpc, self.q_upper_mpc)
        # What a solve may return (1e-3 beyond the bounds, then clipped back).
        self._bounds_tol = {m: (lo - 1e-3, hi + 1e-3) for m, (lo, hi) in self._bounds.items()}

        self.problem = prob = ArmProblem(
            config=cfg, n=n, nx=nx, nu=nu, K=K, dt=self.dt, nw=nw, layout=self.layout,
            n_slack=self.n_slack, tau_joints=self.tau_joints, tau_max=self.tau_max,
            ee_world=self.ee_world, arm_rnea=self.arm_rnea, bounds=self._bounds,
        )  # fmt: skip
        self.solver, self.torque_compiled = build_solver(prob, p)
        self._ee_plan, self._tau_plan = plan_functions(self.ee_world, self.arm_rnea, K, n)

    # -- state ----------------------------------------------------------------------------
    def set_payload(self, kg: float) -> None:
        """A known load of ``kg`` in the hand: its weight and inertia enter the planned
        torques (the torque bound, ``lab.robot.hand_load``); 0 removes it."""
        self.payload_kg = check_load_kg(kg)

    def reset(self) -> None:
        """Forget the previous plan (the next ``step`` starts from a resting guess)."""
        self._w_prev: np.ndarray | None = None
        self._t_prev: float | None = None
        self._target_prev: np.ndarray | None = None
        self.motion.reset()
        self.gait_offset.reset()
        self.station.reset()
        self.reseed.reset()
        self.transit.reset()
        self._short_m = 0.0  # how far the last plan's end stops short of its target (m)
        self._sway = np.zeros((self.K + 1, 3))  # the last tick's sway ahead (``base_sway``)
        self._standoff: np.ndarray | None = None  # the last tick's standoff (``station``)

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
        q_goal = np.clip(q_goal, self.q_lower_mpc, self.q_upper_mpc)
        cfg = self.config
        path, speed, acc = min_jerk_path(self.t_grid, q, q_goal, cfg.omega_max)
        prev = self._w_prev if keep_base else None
        keep = prev is not None
        L = self.plan_layout
        X, U = L.split(prev.copy() if prev is not None else L.resting(b, q))
        X[:, NXB : NXB + self.n], X[:, NXB + self.n :] = path, speed
        U[:, NB_U : NB_U + self.n] = np.clip(acc[:-1], -cfg.alpha_max, cfg.alpha_max)
        self._w_prev = self.plan_layout.join(X, U)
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
        t_now = tick_time(t, self._t_prev, self.dt)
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
        c = self.config
        q_c, qd_c = clamp_joint_state(q, qd, self.q_lower_mpc, self.q_upper_mpc, c.omega_max,
                                      c.alpha_max)  # fmt: skip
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
                                 command, gait_phase, mobile, point_at_t0(target_w))  # fmt: skip
        target0 = target[0].copy()  # the prepared target at t0
        target = self._aim(b, q_c, target, pvec, mobile, t_now, notes)
        # Initial guess: the previous plan shifted by the elapsed time (by the solver for
        # less than a node, the usual case).
        shift = 0.0
        if self._w_prev is None:
            w_prev = self.plan_layout.resting(b, q_c)
        elif self._t_prev is None:
            w_prev = self._w_prev
        else:
            shift = max(0.0, t_now - self._t_prev)
            w_prev = self._w_prev
            if shift >= self.dt:
                w_prev, shift = self.plan_layout.shifted(w_prev, shift), 0.0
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
        if self.config.reseed and not self.transit.active and self.reseed.due(t_now, self._short_m):
            if self._reseed(b, q_c, X, target[-1], t_now, target0):
                self.reseed.fired(t_now)
                notes.append("re-seeded from the inverse kinematics")
        return self._result(w, t_now, target, target_err, t_start, status, "; ".join(notes))

    def _reseed(self, b: np.ndarray, q: np.ndarray, X_end: np.ndarray, target_end: np.ndarray,
                t: float, target0: np.ndarray) -> bool:  # fmt: skip
        """Seed the next tick with a joint path to ``reseed.reseed_posture`` for the plan's
        final state ``X_end`` and follow it (``Transit``, for ``target0``, the target at
        t0, from time ``t``); whether there was one."""
        if self._ik is None:
            from lab.control.ik import ArmIk

            self._ik = ArmIk(self.desc)
        q_new = reseed_posture(self._ik, self.arm_rnea, self.tau_max, target_end, X_end[0:NB],
                               X_end[NXB : NXB + self.n], self.config.reseed_reach_m,
                               self.payload_kg)  # fmt: skip
        if q_new is not None:
            self.warm_start(b, q, q_new, keep_base=True)
            if self.config.reseed_transit:
                self.transit.start(t, q, q_new, self.config.omega_max, target0)
        return q_new is not None

    def _fill_params(self, b: np.ndarray, q_c: np.ndarray, qd_c: np.ndarray, target: np.ndarray,
                     target_err: float, t_now: float, base_twist: Any, command: Any,
                     gait_phase: float | None, mobile: bool,
                     asked: np.ndarray | None) -> np.ndarray:  # fmt: skip
        """The tick's parameter vector (``ParamLayout``), filled in place; ``asked``: the
        target at t0 as asked, before the workspace clamp (None: not a finite point)."""
        n, W, L = self.n, self.config.weights, self.layout
        pvec = self._pvec
        pvec[0:NB] = b
        phase = gait_phase if self.config.gait_ripple else None
        # the sway is learned and forecast while the base stands (held, or pinned)
        standing = self.config.gait_sway and (not mobile or self.station.anchor is not None)
        self.motion.update(t_now, b[2:5], phase, planar=b[[0, 1, 5]] if standing else None)
        v0, pvec[I_C:NXB] = self._base_motion(t_now, base_twist, command)
        if standing and finite3(base_twist) is not None:  # the smooth motion
            v0 = v0 - self.motion.sway_rate()
        pvec[I_V:I_C] = v0
        pvec[NXB : NXB + n] = q_c
        pvec[NXB + n : L.nx] = qd_c
        pvec[L.target] = target.ravel()  # node-major: CasADi's column k is node k's target
        pvec[L.q_nom] = self.q_nominal
        pvec[L.base] = self.base_params.as_array()
        self._sway = self.base_sway if standing else np.zeros((self.K + 1, 3))
        pvec[L.rest] = np.hstack([self.base_rest, self._sway]).ravel()
        may_walk = self.config.station_keeping and mobile
        reach0 = target[0] if target_err < 1e-3 else None  # None: clamped, out of reach
        anchor = self.station.update(b, reach0, pvec[I_C:NXB], self._short_m, may_walk, t_now)
        goal = None
        if anchor is None and may_walk and self.config.standoff:
            goal = standoff(self.workspace, b, asked) if asked is not None else None
        self._standoff = goal
        if anchor is not None:  # held: the arm moves as on a pinned base
            point, weights, alpha = anchor, (W.anchor_xy, W.anchor_yaw), W.alpha_station
        elif goal is not None:  # walking to the standoff, its heading free
            point, weights, alpha = goal, (W.standoff_xy, 0.0), W.alpha_walking
        else:
            point, weights, alpha = 0.0, (0.0, 0.0), W.alpha_walking
        pvec[L.anchor], pvec[L.anchor_w], pvec[L.alpha] = point, weights, alpha
        pvec[L.track] = (W.ee_station, W.omega_station) if anchor is not None else (W.ee, W.omega)
        pvec[L.load] = self.payload_kg
        return pvec

    def _aim(self, b: np.ndarray, q: np.ndarray, target: np.ndarray, pvec: np.ndarray,
             mobile: bool, t_now: float, notes: list[str]) -> np.ndarray:  # fmt: skip
        """The target (K+1, 3) the plan aims at, written into ``pvec``. While a re-seed's
        transit runs (``reseed.Transit``): the path's own end-effector ``FK(b, q_path(t_k))``
        at each node. Else ``target`` less the gait offset (``gait_offset``) while a gait
        clock runs, the base stands (held at its anchor, or pinned) and the target stands
        still (within ``STILL_TARGET_M`` over the horizon), after learning the measured
        error at the clock's phase; ``target`` itself otherwise."""
        path = self.transit.joints(t_now, self.t_grid, target[0])
        if path is not None:
            aim = np.array([np.asarray(self.ee_world(b, qk)).ravel() for qk in path])
            pvec[self.layout.target] = aim.ravel()
            notes.append("in transit to a re-seed posture")
            return aim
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
        pvec[self.layout.target] = aim.ravel()
        return aim

    def _base_motion(self, t_now: float, base_twist: Any, command: Any) -> tuple[np.ndarray, ...]:
        """The base velocity and command at ``t_now`` (the MPC's initial state): the
        measured twist, or the previous plan's prediction; the caller's command, or the
        previous plan's command at ``t_now`` (so it is continuous), or, with no plan yet,
        the measured velocity. The command is clamped into its bounds."""
        cfg = self.config
        v_pred = c_prev = None
        if self._w_prev is not None and self._t_prev is not None:
            v_pred, c_prev = self.plan_layout.motion_at(self._w_prev, t_now - self._t_prev)
        elif self._w_prev is not None:  # a warm start: its command
            v_pred = c_prev = self.plan_layout.split(self._w_prev)[0][0, I_C:NXB]
        v0 = finite3(base_twist)
        if v0 is None:
            v0 = v_pred if v_pred is not None else np.zeros(3)
        c0 = finite3(command)
        if c0 is None:
            c0 = c_prev if c_prev is not None else v0
        return v0, clamp_command(c0, cfg.v_max, cfg.w_z_max, cfg.v_max_turning)

    def _prepare_target(
        self, b: np.ndarray, q: np.ndarray, target_w: Any
    ) -> tuple[np.ndarray, float, bool]:
        """``targets.prepare_target`` around the current base; a non-finite row takes the
        last tick's target there, or the end-effector's position."""
        floor_z = b[2] - self.base_params.h_des + self.config.ground_clearance
        extra = self.config.v_max * self.config.horizon_s if self.mobile_base else 0.0

        def fill() -> np.ndarray:
            if self._target_prev is not None:
                return self._target_prev
            return np.repeat(np.asarray(self.ee_world(b, q)).reshape(1, 3), self.K + 1, axis=0)

        return prepare_target(self.workspace, b, target_w, self.K, floor_z, extra, fill)

    def _ee_of_plan(self, base_pose: np.ndarray, q: np.ndarray) -> np.ndarray:
        return np.asarray(self._ee_plan(base_pose, q))

    def _tau_of_plan(self, res: MpcResult) -> np.ndarray:
        bp = res.base_pose[:-1, 3:5]
        return np.asarray(self._tau_plan(bp, res.q[:-1], res.qd[:-1], res.qdd, res.load_kg))

    def _result(self, w: np.ndarray, t_now: float, target: np.ndarray, target_err: float,
                t_start: tuple[float, float], status: MpcStatus,
                message: str) -> MpcResult:  # fmt: skip
        n, cfg = self.n, self.config
        X, U = self.plan_layout.split(w)
        # the linearised ellipse constraint can overshoot for one tick
        cmd = clamp_command(X[0, I_C:NXB], cfg.v_max, cfg.w_z_max, cfg.v_max_turning)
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
            standoff=self._standoff,
            load_kg=self.payload_kg,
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
        t_now = tick_time(t, self._t_prev, self.dt)
        if self._w_prev is not None:
            shift = t_now - self._t_prev if self._t_prev is not None else 0.0
            w = self.plan_layout.shifted(self._w_prev, shift)
        else:
            b = np.array([0.0, 0.0, self.base_params.h_des, 0.0, 0.0, 0.0])
            w = self.plan_layout.resting(b, self.q_nominal)
        w = self.plan_layout.parked(w)  # a fallback plan never drives the base
        X = self.plan_layout.split(w)[0]
        self._w_prev, self._t_prev = w, t_now
        target = self._target_prev
        if target is None:
            target = self._ee_of_plan(X[:, 0:NB], X[:, NXB : NXB + self.n])
        return self._result(w, t_now, target, 0.0, t_start, status, msg)
