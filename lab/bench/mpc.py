"""Benchmark: arm MPC solve time and end-effector tracking per arm configuration.

    python -m lab.bench.mpc [--quick] [--arms heavy,light] [--seconds 6] [--no-ipopt]

Prints, per arm configuration, the median and p99 time of a whole MPC tick
(``MpcResult.solve_time_s``: solver plus bookkeeping, one Python thread, HPIPM
single-threaded) and the rate they correspond to, with the end-effector tracking RMS

* on the plan: the MPC's own model executed perfectly (the next tick starts from the plan
  at ``t + 10 ms``), and
* in MuJoCo closed loop: ALMA with the base welded, the computed-torque controller
  (``lab.control.arm_controller``) at the physics rate (200 Hz) and the MPC at 100 Hz.

Scenarios:
  exp2    the paper's Experiment 2 reference ``p(tau) = [0.5, 0.5 sin(tau / 0.6), 1.1]`` m
          in the world frame, with the base origin at (0, 0, 0.5) m, level, heading +x: in
          the base frame ``[0.5, 0.5 sin(tau / 0.6), 0.6]``. The MPC sees the reference
          over its horizon (preview). RMS over ``t >= 1.5 s`` (the arm starts at rest).
  random  reachable targets (forward kinematics of random joint configurations, above the
          trunk) held 1.5 s each, given without preview, so every hold starts with an
          unannounced jump (a dragged gizmo); the error is the one left at the end of each
          hold (median over holds).

Torques: ``tau pl`` is the largest joint torque a plan asks over its first interval (the
MPC's inverse dynamics, ``MpcResult.tau[0]``), ``tau cl`` the largest the closed-loop
computed-torque controller asks before clipping to the drives' limit (40 Nm).

The heavy arm is also run without the torque bound (``random no-tau``: same targets), solved
to convergence by IPOPT on the same NLP (warm-started the same way) for the solver
comparison, and with a mobile base (plan only). Timings depend on the machine's load: the
header prints the load average. Nothing here asserts a timing.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np
import tyro

from lab.control.arm_controller import ArmComputedTorque
from lab.control.ik import build_welded_mujoco
from lab.control.mpc import ArmMpc, BaseModelParams, MpcConfig, MpcResult
from lab.robot import build_alma
from lab.robot.description import RobotDescription
from lab.robot.spatial import rpy_to_matrix

ARMS = ("light", "heavy", "long", "wrist", "brick")
BASE_POSE = np.array([0.0, 0.0, 0.5, 0.0, 0.0, 0.0])  # welded base: origin 0.5 m up, level
PHYSICS_DT = 0.005  # s (200 Hz)
MPC_EVERY = 2  # physics steps per MPC tick (100 Hz)
TICK_DT = PHYSICS_DT * MPC_EVERY
Reference = Callable[[np.ndarray], np.ndarray]  # absolute times (M,) -> world points (M, 3)


def exp2_reference(t: np.ndarray) -> np.ndarray:
    """(M, 3) paper Experiment 2 reference in the world frame (module docstring)."""
    t = np.asarray(t, dtype=float)
    return np.stack([np.full_like(t, 0.5), 0.5 * np.sin(t / 0.6), np.full_like(t, 1.1)], -1)


def random_targets(
    desc: RobotDescription, mpc: ArmMpc, count: int, rng: np.random.Generator
) -> np.ndarray:
    """(count, 3) reachable world targets for the welded base ``BASE_POSE``: end-effector
    positions of random joint configurations inside the limits, above the trunk top and
    0.05 m inside the workspace shell."""
    ws = mpc.workspace
    out: list[np.ndarray] = []
    while len(out) < count:
        q = rng.uniform(mpc.q_lower_mpc, mpc.q_upper_mpc)
        p_b = np.asarray(mpc.arm_fk(q)[0]).ravel()
        r = np.linalg.norm(p_b - ws.shoulder_b)
        if p_b[2] > ws.box_hi[2] + 0.1 and ws.r_min + 0.05 < r < ws.r_max - 0.05:
            out.append(BASE_POSE[0:3] + rpy_to_matrix(BASE_POSE[3:6]) @ p_b)
    return np.array(out)


def piecewise_reference(targets: np.ndarray, hold_s: float) -> Reference:
    """Reference holding ``targets[i]`` over ``[i hold_s, (i + 1) hold_s)`` (last one kept)."""

    def ref(t: np.ndarray) -> np.ndarray:
        idx = np.clip((np.asarray(t) / hold_s).astype(int), 0, len(targets) - 1)
        return targets[idx]

    return ref


@dataclass
class RunLog:
    """Per-tick solve times (s), statuses, planned torques (Nm), and per-sample times / EE
    errors (m) / requested torques (Nm)."""

    solve_s: list[float] = field(default_factory=list)
    cpu_s: list[float] = field(default_factory=list)
    status: list[str] = field(default_factory=list)
    t: list[float] = field(default_factory=list)
    err: list[float] = field(default_factory=list)
    tau_plan: list[float] = field(default_factory=list)  # max |tau| of each plan's 1st interval
    tau_req: list[float] = field(default_factory=list)  # max |tau| the controller asks (unclipped)
    cmd: list[np.ndarray] = field(default_factory=list)  # base command (3,) per tick (walks)

    def rms(self, t_from: float = 0.0) -> float:
        t, e = np.array(self.t), np.array(self.err)
        sel = e[t >= t_from]
        return float(np.sqrt(np.mean(sel**2))) if sel.size else float("nan")

    def at(self, times: np.ndarray) -> np.ndarray:
        """Errors at the samples closest before ``times``."""
        t, e = np.array(self.t), np.array(self.err)
        idx = np.clip(np.searchsorted(t, times, side="right") - 1, 0, len(t) - 1)
        return e[idx]


def _target(mpc: ArmMpc, ref: Reference, t: float, preview: bool) -> np.ndarray:
    """What the MPC is given at ``t``: the reference over its horizon, or only ``ref(t)``."""
    return ref(mpc.time_grid(t)) if preview else ref(np.array([t]))[0]


def run_plan(mpc: ArmMpc, ref: Reference, seconds: float, preview: bool = True) -> RunLog:
    """The MPC on its own model: each tick starts from the previous plan at ``t + 10 ms``
    (base included when the base is mobile). Error: planned EE at ``t0`` vs ``ref(t0)``.
    ``preview``: the MPC sees the reference over its horizon (else only its value now)."""
    mpc.reset()
    log = RunLog()
    b = BASE_POSE.copy()
    q = np.array(mpc.desc.arm.rest_q if mpc.desc.arm else [], dtype=float)
    qd = np.zeros_like(q)
    for k in range(round(seconds / TICK_DT)):
        t = k * TICK_DT
        res = mpc.step(b, q, qd, _target(mpc, ref, t, preview), t)
        log.solve_s.append(res.solve_time_s)
        log.cpu_s.append(res.cpu_time_s)
        log.status.append(str(res.status))
        log.t.append(t)
        log.err.append(float(np.linalg.norm(res.ee_w[0] - ref(np.array([t]))[0])))
        log.tau_plan.append(float(np.abs(res.tau[0]).max()))
        q, qd, _ = res.joint_reference(t + TICK_DT)
        s = TICK_DT / mpc.dt  # base moves linearly over the first interval
        b = res.base_pose[0] + s * (res.base_pose[1] - res.base_pose[0])
    return log


def walk_targets(count: int, rng: np.random.Generator, half: float = 1.5) -> np.ndarray:
    """(count, 3) paper Experiment 1 targets on flat ground: uniform in the square
    ``[-half, half]^2`` m around the origin, U(0.6, 1.1) m high."""
    xy = rng.uniform(-half, half, (count, 2))
    return np.concatenate([xy, rng.uniform(0.6, 1.1, (count, 1))], axis=1)


@dataclass(frozen=True)
class LaggedBase:
    """A stand-in for the walking robot: its heading-frame velocity follows the command
    with a first-order lag after a dead time, ``v'(t) = kappa (c(t - delay) - v)``, and the
    twist the MPC is given carries a trot-like ripple of amplitude ``ripple`` (m/s, rad/s
    on w_z) at ``ripple_hz``, lateral and yaw in phase."""

    kappa: tuple[float, float, float] = (12.0, 12.0, 20.0)
    delay_s: float = 0.02
    ripple: float = 0.05
    ripple_hz: float = 1.3


def run_walk(
    mpc: ArmMpc, ref: Reference, seconds: float, plant: LaggedBase | None = None
) -> RunLog:
    """The mobile MPC driving ``LaggedBase`` (the arm follows the plan exactly) from
    ``BASE_POSE``, with the reference's value now (no preview: a target that jumps). The
    command is read from the plan at each tick (``base_cmd_at``); error: planned EE at
    ``t0`` (from the true base pose) vs ``ref(t0)``."""
    plant = plant or LaggedBase()
    mpc.reset()
    mpc.mobile_base = True
    log = RunLog()
    b = BASE_POSE.copy()
    q = np.array(mpc.desc.arm.rest_q if mpc.desc.arm else [], dtype=float)
    qd = np.zeros_like(q)
    v = np.zeros(3)
    kappa = np.array(plant.kappa)
    lag = max(0, round(plant.delay_s / TICK_DT))
    sent: list[np.ndarray] = [np.zeros(3)] * (lag + 1)
    for k in range(round(seconds / TICK_DT)):
        t = k * TICK_DT
        wobble = plant.ripple * math.sin(2.0 * math.pi * plant.ripple_hz * t)
        twist = v + np.array([0.0, wobble, wobble])
        res = mpc.step(b, q, qd, ref(np.array([t]))[0], t, base_twist=twist)
        cmd = res.base_cmd_at(t)
        log.solve_s.append(res.solve_time_s)
        log.cpu_s.append(res.cpu_time_s)
        log.status.append(str(res.status))
        log.t.append(t)
        log.err.append(float(np.linalg.norm(res.ee_w[0] - ref(np.array([t]))[0])))
        log.tau_plan.append(float(np.abs(res.tau[0]).max()))
        log.cmd.append(cmd)
        sent = [*sent[1:], cmd]
        v = v + (1.0 - np.exp(-kappa * TICK_DT)) * (sent[0] - v)
        c, s_ = math.cos(b[5]), math.sin(b[5])
        b[0] += TICK_DT * (c * v[0] - s_ * v[1])
        b[1] += TICK_DT * (s_ * v[0] + c * v[1])
        b[5] += TICK_DT * v[2]
        q, qd, _ = res.joint_reference(t + TICK_DT)
    return log


def command_figures(log: RunLog) -> tuple[float, float, float]:
    """(reversals per minute, largest |change of (v_x, v_y)| and of w_z over 0.1 s) of a
    walk's commands (``lab.eval.soak``'s definitions)."""
    from lab.eval.command_stats import count_reversals, max_change

    c = np.array(log.cmd)
    minutes = len(c) * TICK_DT / 60.0
    lin, yaw = max_change(c, TICK_DT)
    return float(count_reversals(c).sum() / minutes), lin, yaw


StepHook = Callable[[float, mujoco.MjModel, mujoco.MjData, MpcResult], None]


def run_closed_loop(
    desc: RobotDescription,
    mpc: ArmMpc,
    ref: Reference,
    seconds: float,
    on_step: StepHook | None = None,
    preview: bool = True,
) -> RunLog:
    """MuJoCo closed loop, base welded at ``BASE_POSE``: computed torque every physics step
    (200 Hz), MPC every ``MPC_EVERY`` steps from the measured joint state. ``on_step(t,
    model, data, plan)`` runs after each ``mj_step`` (``data.sensordata`` then belongs to the
    state at ``t``, the step's start). Error: MuJoCo EE vs ``ref(t)``."""
    model = build_welded_mujoco(desc, BASE_POSE[0:3], BASE_POSE[3:6])
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("stand").id)
    ctrl = ArmComputedTorque(desc, model)
    probe = ArmComputedTorque(desc, model, effort=np.inf)  # the request before clipping
    ee = model.site(desc.arm.ee_site if desc.arm else "ee").id
    mpc.reset()
    mpc.mobile_base = False
    log = RunLog()
    plan: MpcResult | None = None
    mujoco.mj_forward(model, data)
    for k in range(round(seconds / PHYSICS_DT)):
        t = k * PHYSICS_DT
        if k % MPC_EVERY == 0:
            q, qd = data.qpos[ctrl.arm_qpos], data.qvel[ctrl.arm_dof]
            plan = mpc.step(BASE_POSE, q, qd, _target(mpc, ref, t, preview), t)
            log.solve_s.append(plan.solve_time_s)
            log.cpu_s.append(plan.cpu_time_s)
            log.status.append(str(plan.status))
            log.tau_plan.append(float(np.abs(plan.tau[0]).max()))
        assert plan is not None
        log.t.append(t)
        log.err.append(float(np.linalg.norm(data.site_xpos[ee] - ref(np.array([t]))[0])))
        log.tau_req.append(float(np.abs(probe.torque_from_plan(data, plan, t)).max()))
        ctrl.apply(data, plan, t)
        mujoco.mj_step(model, data)
        if on_step is not None:
            on_step(t, model, data, plan)
    return log


def _stats(seconds: list[float]) -> tuple[float, float]:
    a = np.array(seconds) * 1e3
    return float(np.median(a)), float(np.percentile(a, 99))


def _row(arm: str, scenario: str, logs: list[RunLog], plan_err: float, cl_err: float | None) -> str:
    """One table row; times pooled over ``logs`` (the plan-only and closed-loop runs)."""
    med, p99 = _stats([s for g in logs for s in g.solve_s])
    cmed, cp99 = _stats([s for g in logs for s in g.cpu_s])
    cl = f"{cl_err * 1e3:8.2f}" if cl_err is not None else "       -"
    ok = ("ok", "target_adjusted", "state_clamped")
    bad = sum(s not in ok for g in logs for s in g.status)
    ticks = sum(len(g.solve_s) for g in logs)
    tau_plan = max(v for g in logs for v in g.tau_plan)
    req = [v for g in logs for v in g.tau_req]
    tau_req = f"{max(req):6.1f}" if req else "     -"
    return (
        f"{arm:>7} {scenario:>13} {ticks:6d} {med:7.3f} {p99:7.3f} {1e3 / med:7.0f} "
        f"{1e3 / p99:7.0f} {cmed:7.3f} {cp99:7.3f} {plan_err * 1e3:8.2f} {cl} {bad:5d} "
        f"{tau_plan:6.1f} {tau_req}"
    )


@dataclass
class MpcBenchArgs:
    """Benchmark: arm MPC solve time and end-effector tracking per arm configuration."""

    quick: bool = False  # heavy arm only, short runs (CI)
    arms: str = ",".join(ARMS)  # comma list out of light, heavy, long, wrist, brick
    seconds: float = 6.0  # length of the exp2 runs
    targets: int = 6  # random targets per configuration
    ipopt: bool = True  # run the IPOPT comparison (--no-ipopt skips it)
    seed: int = 0


def _ready(mpc: ArmMpc) -> ArmMpc:
    """``mpc`` with its compiled QP construction installed (the first use of a cold cache
    builds it), so that every timed tick runs the same code, and its CPU clock read."""
    mpc.measure_cpu_time = True
    swap = getattr(mpc.solver, "swap_compiled", None)
    if swap is not None:
        swap(None)
    return mpc


def main() -> None:
    args = tyro.cli(MpcBenchArgs)
    arms = [a.strip() for a in args.arms.split(",") if a.strip()]
    bad = [a for a in arms if a not in ARMS]
    if bad:
        raise SystemExit(f"--arms: unknown arm configuration(s) {bad}; choose from {list(ARMS)}")
    seconds, n_targets = args.seconds, args.targets
    if args.quick:
        arms, seconds, n_targets = ["heavy"], 3.0, 3
    rng = np.random.default_rng(args.seed)
    params = BaseModelParams(h_des=float(BASE_POSE[2]))  # the welded height
    cfg = MpcConfig(mobile_base=False)
    load = os.getloadavg()
    print(
        f"arm MPC: horizon {cfg.horizon_s:.1f} s, {cfg.nodes} nodes, RTI (one Gauss-Newton "
        f"QP, HPIPM <= {cfg.qp_iter_max} iterations), torque bound "
        f"{cfg.torque_margin:.2f} x effort; MPC {1 / TICK_DT:.0f} Hz, physics "
        f"{1 / PHYSICS_DT:.0f} Hz; "
        f"load average {load[0]:.2f} on {os.cpu_count()} CPUs"
    )
    print(
        "times: whole MPC tick (ms; wall clock, and CPU time of the thread, which excludes\n"
        "preemption by other processes), plan-only and closed-loop ticks pooled. plan/closed:\n"
        "EE tracking RMS (exp2, t >= 1.5 s) or median error at the end of each 1.5 s hold\n"
        "(random), mm. fails: fallback / invalid-state ticks. tau pl: largest |joint torque|\n"
        "a plan asks over its first interval; tau cl: largest torque the closed-loop\n"
        "controller asks before clipping to the drives' 40 Nm (Nm)."
    )
    print(
        f"{'config':>7} {'scenario':>13} {'ticks':>6} {'med ms':>7} {'p99 ms':>7} "
        f"{'med Hz':>7} {'p99 Hz':>7} {'cpu med':>7} {'cpu p99':>7} {'plan mm':>8} "
        f"{'closed':>8} {'fails':>5} {'tau pl':>6} {'tau cl':>6}"
    )
    t_start = time.perf_counter()
    hold = 1.5
    walks: list[tuple[float, float, float]] = []
    for arm in arms:
        desc = build_alma(arm)
        mpc = _ready(ArmMpc(desc, cfg, params))
        log = run_plan(mpc, exp2_reference, seconds)
        cl = run_closed_loop(desc, mpc, exp2_reference, seconds)
        print(_row(arm, "exp2", [log, cl], log.rms(1.5), cl.rms(1.5)))
        targets = random_targets(desc, mpc, n_targets, rng)
        ref = piecewise_reference(targets, hold)
        ends = hold * (np.arange(n_targets) + 1) - 1e-6
        log = run_plan(mpc, ref, hold * n_targets, preview=False)
        cl = run_closed_loop(desc, mpc, ref, hold * n_targets, preview=False)
        plan_end = float(np.median(log.at(ends)))
        print(_row(arm, "random", [log, cl], plan_end, float(np.median(cl.at(ends)))))
        if arm == "heavy":
            free = _ready(ArmMpc(desc, MpcConfig(mobile_base=False, torque_limit=False), params))
            log = run_plan(free, ref, hold * n_targets, preview=False)
            cl = run_closed_loop(desc, free, ref, hold * n_targets, preview=False)
            plan_end = float(np.median(log.at(ends)))
            row = _row(arm, "random no-tau", [log, cl], plan_end, float(np.median(cl.at(ends))))
            print(row)
            mobile = _ready(ArmMpc(desc, MpcConfig(mobile_base=True), params))
            log = run_plan(mobile, exp2_reference, seconds)
            print(_row(arm, "exp2 mobile", [log], log.rms(1.5), None))
            n_walk = 4 if args.quick else 12
            walk = walk_targets(n_walk, rng)
            log = run_walk(mobile, piecewise_reference(walk, 5.0), 5.0 * n_walk)
            ends = 5.0 * (np.arange(n_walk) + 1) - 1e-6
            print(_row(arm, "exp1 walk", [log], float(np.median(log.at(ends))), None))
            walks.append(command_figures(log))
            if args.ipopt:
                ipopt = ArmMpc(desc, MpcConfig(mobile_base=False, solver="ipopt"), params)
                log = run_plan(ipopt, exp2_reference, seconds)
                print(_row(arm, "exp2 IPOPT", [log], log.rms(1.5), None))
    for rev, lin, yaw in walks:
        print(
            f"exp1 walk (heavy, mobile base, lagged-base stand-in): base command reversals "
            f"{rev:.1f}/min, largest change per 0.1 s {lin:.3f} m/s, {yaw:.3f} rad/s"
        )
    print(f"total {time.perf_counter() - t_start:.1f} s")


if __name__ == "__main__":
    main()
