"""End-effector tracking in the app's loop (``AlmaSim``), with each error split by cause.

    python -m lab.eval.tracking --policy ours --arm heavy

References, on flat ground unless said, the robot standing where it spawned:

- ``steps``: six target steps within the arm's reach (base-frame offsets of 0.2-0.36 m
  from the settled end-effector: forward, up, down, sideways and two diagonals), each held
  ``step_s`` = 3 s, then back to the start for 2 s. Figures: the settle times to 1 cm and
  3 cm (after the step, the time from which the error stays below; inf when it never
  does) and the final error (median over the last 0.5 s of the hold).
- ``moving``: a target swinging sideways through the settled end-effector,
  ``p = p_0 + R_b [0, A sin(omega t), 0]`` with ``A`` = 0.2 m and ``omega = v / A`` for peak
  speeds ``v`` of 0.2, 0.5 and 0.8 m/s, 10 s each. Figures: mean and 95th percentile of
  the error after the first 2 s.
- ``reach``: a target 1.5 m ahead at the start's height, beyond the arm: the base walks.
  Figures: time until the error stays under 3 cm, the final error, the distance walked.
- ``idle``: nothing touched for 60 s. Figures: the base's drift (m/min, deg/min) and the
  end-effector's mean and largest error.
- ``exp1``: the paper's Experiment 1 (``lab.eval.soak``, rough ground): the error at the
  end of each 5-s hold, median and 90th percentile, and the falls.

**The split.** With ``p_ee`` measured, ``p*`` the target, and the plan made ``lookahead_s``
(0.2 s) earlier giving at time ``t`` the target it tracks ``p*_plan(t)`` (its preview of
a moving target), the joints ``q_plan(t)``, the base pose ``b_plan(t)`` and the
end-effector ``FK(b_plan(t), q_plan(t))``::

    p_ee - p*  =  [p*_plan - p*]                                the preview's error
               +  [FK(b_plan, q_plan) - p*_plan]                the plan's own error
               +  [FK(b_meas, q_plan) - FK(b_plan, q_plan)]     the base model's error
               +  [p_ee - FK(b_meas, q_plan)]                   execution (and replanning)

The four terms sum to the error exactly; their mean norms over the step and moving
samples say where the error comes from: a target that moved otherwise than foreseen, a
plan that misses its target, a base that does not move as the plan expects, or an arm
that does not follow the plan.

A row of kind ``tracking`` is appended to the policy's training run's ``evals.csv``.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from lab.control.mpc import MpcConfig, MpcResult
from lab.deploy.sim import AlmaSim

REFERENCES = ("steps", "moving", "reach", "idle", "exp1")
STEP_OFFSETS_B = (
    (0.2, 0.0, 0.0),
    (0.0, 0.0, 0.2),
    (0.0, 0.0, -0.2),
    (0.0, 0.25, 0.0),
    (0.2, 0.2, 0.1),
    (-0.2, 0.0, 0.15),
)  # m, base frame, from the settled end-effector
MOVING_SPEEDS = (0.2, 0.5, 0.8)  # m/s, peak
MOVING_AMPLITUDE_M = 0.2
REACH_AHEAD_M = 1.5
SETTLE_S = 3.0  # the robot stands this long before the first reference


@dataclass
class SplitLog:
    """The error split of the module docstring, sampled at every MPC tick."""

    lookahead_s: float = 0.2
    total: list[float] = field(default_factory=list)
    preview: list[float] = field(default_factory=list)
    plan: list[float] = field(default_factory=list)
    base: list[float] = field(default_factory=list)
    execution: list[float] = field(default_factory=list)
    fallbacks: int = 0  # plans that were not solved (``MpcResult.ok`` false)
    _plans: deque = field(default_factory=lambda: deque(maxlen=200), repr=False)

    def sample(self, sim: AlmaSim) -> float:
        """Record the split at the sim's current time; returns the total error (m)."""
        plan = sim.plan
        if plan is not None and (not self._plans or self._plans[-1] is not plan):
            self._plans.append(plan)
            self.fallbacks += not plan.ok
        err = sim.ee_w - sim.target_w
        old = self._plan_at(sim.time - self.lookahead_s)
        if old is not None:
            ee_fn = sim.stack.mpc.ee_world
            q, _, _ = old.joint_reference(sim.time)
            b_plan = _base_at(old, sim.time)
            ee_plan = np.asarray(ee_fn(b_plan, q)).ravel()
            ee_meas_base = np.asarray(ee_fn(sim._base_pose6(), q)).ravel()
            s = min(max(sim.time - old.t0, 0.0), float(old.t[-1]))
            aim = np.array([np.interp(s, old.t, old.target_w[:, i]) for i in range(3)])
            self.total.append(float(np.linalg.norm(err)))
            self.preview.append(float(np.linalg.norm(aim - sim.target_w)))
            self.plan.append(float(np.linalg.norm(ee_plan - aim)))
            self.base.append(float(np.linalg.norm(ee_meas_base - ee_plan)))
            self.execution.append(float(np.linalg.norm(sim.ee_w - ee_meas_base)))
        return float(np.linalg.norm(err))

    def _plan_at(self, t: float) -> MpcResult | None:
        """The latest plan made at or before ``t``."""
        for p in reversed(self._plans):
            if p.t0 <= t + 1e-9:
                return p
        return None

    def means(self) -> dict[str, float]:
        return {
            f"split_{k}_m": float(np.mean(getattr(self, k))) if self.total else math.nan
            for k in ("total", "preview", "plan", "base", "execution")
        }


def _base_at(plan: MpcResult, t_abs: float) -> np.ndarray:
    """The plan's base pose (6,) at ``t_abs``, linear between nodes."""
    s = min(max(t_abs - plan.t0, 0.0), float(plan.t[-1]))
    return np.array([np.interp(s, plan.t, plan.base_pose[:, i]) for i in range(6)])


def _settle_time(err: np.ndarray, dt: float, bound: float) -> float:
    """Time from which ``err`` stays below ``bound`` (inf when its last sample does not)."""
    above = np.flatnonzero(err >= bound)
    if above.size == 0:
        return 0.0
    if above[-1] == err.size - 1:
        return math.inf
    return float((above[-1] + 1) * dt)


class _Run:
    """One robot working through the references, recording the split."""

    def __init__(self, sim: AlmaSim, split: SplitLog) -> None:
        self.sim, self.split = sim, split
        self.dt = sim.model.opt.timestep * sim.mpc_every
        sim.step(round(SETTLE_S / sim.model.opt.timestep))
        self.home_w = sim.ee_w.copy()
        self.R0 = sim.base_frame()[1].copy()

    def run(self, seconds: float, target=None, record: bool = True) -> np.ndarray:
        """Step ``seconds``; ``target(t)`` (t from now) is set at every MPC tick. The error
        at every tick."""
        sim, n = self.sim, round(seconds / self.dt)
        t0, out = sim.time, np.zeros(n)
        for i in range(n):
            if target is not None:
                sim.set_target(target(sim.time - t0))
            sim.step(sim.mpc_every)
            out[i] = self.split.sample(sim) if record else np.linalg.norm(sim.ee_w - sim.target_w)
        return out

    def steps(self, step_s: float = 3.0) -> dict:
        settle1, settle3, final = [], [], []
        for off in STEP_OFFSETS_B:
            self.sim.set_target(self.home_w + self.R0 @ np.asarray(off))
            err = self.run(step_s)
            settle1.append(_settle_time(err, self.dt, 0.01))
            settle3.append(_settle_time(err, self.dt, 0.03))
            final.append(float(np.median(err[-round(0.5 / self.dt) :])))
            self.sim.set_target(self.home_w)
            self.run(2.0, record=False)
        return {"settle_1cm_s": settle1, "settle_3cm_s": settle3, "final_m": final}

    def moving(self, seconds: float = 10.0) -> dict:
        out = {}
        for v in MOVING_SPEEDS:
            w = v / MOVING_AMPLITUDE_M
            axis = self.R0[:, 1] * MOVING_AMPLITUDE_M
            err = self.run(seconds, lambda t, w=w, a=axis: self.home_w + a * math.sin(w * t))
            err = err[round(2.0 / self.dt) :]
            out[f"{v:g}"] = {"mean_m": float(err.mean()), "p95_m": float(np.percentile(err, 95))}
            self.sim.set_target(self.home_w)
            self.run(2.0, record=False)
        return out

    def reach(self, seconds: float = 10.0) -> dict:
        sim = self.sim
        start = sim.base_frame()[0][:2].copy()
        far = self.home_w + self.R0[:, 0] * REACH_AHEAD_M
        sim.set_target(far)
        err = self.run(seconds, record=False)
        walked = float(np.linalg.norm(sim.base_frame()[0][:2] - start))
        return {"settle_3cm_s": _settle_time(err, self.dt, 0.03), "final_m": float(err[-1]),
                "walked_m": walked}  # fmt: skip

    def idle(self, seconds: float = 60.0) -> dict:
        sim = self.sim
        p0, R0 = sim.base_frame()
        yaw0 = math.atan2(R0[1, 0], R0[0, 0])
        err = self.run(seconds, record=False)
        p1, R1 = sim.base_frame()
        turn = math.remainder(math.atan2(R1[1, 0], R1[0, 0]) - yaw0, 2 * math.pi)
        return {
            "drift_m_per_min": float(np.linalg.norm(p1[:2] - p0[:2])) * 60.0 / seconds,
            "drift_deg_per_min": abs(math.degrees(turn)) * 60.0 / seconds,
            "ee_mean_m": float(err.mean()),
            "ee_max_m": float(err.max()),
        }


@dataclass
class TrackingResult:
    """Figures of one tracking evaluation (module docstring); empty for a reference not run."""

    policy: str
    arm: str
    steps: dict = field(default_factory=dict)
    moving: dict = field(default_factory=dict)
    reach: dict = field(default_factory=dict)
    idle: dict = field(default_factory=dict)
    exp1: dict = field(default_factory=dict)
    split: dict = field(default_factory=dict)
    falls: int = 0
    mpc_fallbacks: int = 0  # ticks whose plan was not solved (steps and moving)
    wall_s: float = 0.0
    commit: str = "unknown"

    def table(self) -> str:
        """The figures as text lines."""
        lines = [f"tracking: {self.policy} / {self.arm} ({self.wall_s:.0f} s wall)"]
        if self.steps:
            s = self.steps
            lines.append(
                "  steps: settle to 1 cm " + _fmt_s(s["settle_1cm_s"]) + "; to 3 cm "
                + _fmt_s(s["settle_3cm_s"]) + "; final " + _fmt_cm(s["final_m"])
            )  # fmt: skip
        for v, m in self.moving.items():
            lines.append(f"  moving {v} m/s: mean {100 * m['mean_m']:.1f} cm, "
                         f"p95 {100 * m['p95_m']:.1f} cm")  # fmt: skip
        if self.reach:
            r = self.reach
            lines.append(f"  reach {REACH_AHEAD_M} m ahead: within 3 cm after "
                         f"{r['settle_3cm_s']:.1f} s, final {100 * r['final_m']:.1f} cm, "
                         f"walked {r['walked_m']:.2f} m")  # fmt: skip
        if self.idle:
            i = self.idle
            lines.append(
                f"  idle: drift {i['drift_m_per_min']:.2f} m/min, "
                f"{i['drift_deg_per_min']:.1f} deg/min; EE mean "
                f"{100 * i['ee_mean_m']:.1f} cm, max {100 * i['ee_max_m']:.1f} cm"
            )
        if self.exp1:
            e = self.exp1
            lines.append(f"  exp1 {e['minutes']:g} min rough (seed {e['seed']}): hold end median "
                         f"{1e3 * e['median_m']:.0f} mm, p90 {1e3 * e['p90_m']:.0f} mm, "
                         f"{e['falls']} falls")  # fmt: skip
        if self.split:
            s = self.split
            lines.append(
                f"  split (steps + moving, mean |.|): total {100 * s['split_total_m']:.2f} cm; "
                f"preview {100 * s['split_preview_m']:.2f}, plan {100 * s['split_plan_m']:.2f}, "
                f"base model {100 * s['split_base_m']:.2f}, "
                f"execution {100 * s['split_execution_m']:.2f} cm"
            )
        lines.append(f"  falls: {self.falls}; MPC fallbacks: {self.mpc_fallbacks}")
        return "\n".join(lines)


def _fmt_s(v: list[float]) -> str:
    return "/".join("inf" if math.isinf(x) else f"{x:.2f}" for x in v) + " s"


def _fmt_cm(v: list[float]) -> str:
    return "/".join(f"{100 * x:.1f}" for x in v) + " cm"


def run_tracking(
    policy,
    arm: str = "heavy",
    references: tuple[str, ...] = REFERENCES,
    mpc: MpcConfig | None = None,
    exp1_minutes: float = 2.0,
    exp1_seed: int = 0,
    idle_s: float = 60.0,
    name: str | None = None,
    base_feedback: bool = True,
) -> TrackingResult:
    """Run ``references`` (module docstring) with ``policy`` (a Policy panel name, a
    ``LoadedPolicy`` or None for the stance PD) and return the figures; ``base_feedback``
    the arm's (``AlmaSim``), off to measure what it does."""
    from lab.eval.soak import _deploy, run_soak
    from lab.paths import git_commit

    bad = [r for r in references if r not in REFERENCES]
    if bad:
        raise ValueError(f"unknown references {bad}; valid: {list(REFERENCES)}")
    t_start = time.perf_counter()
    commit = git_commit(short=True)
    sim = AlmaSim(arm=arm, scene="flat", mpc_config=mpc, base_feedback=base_feedback)
    label = _deploy(sim, policy) if policy is not None else AlmaSim.STAND
    res = TrackingResult(policy=name or label, arm=arm, commit=commit)
    split = SplitLog()
    run = _Run(sim, split)
    if "steps" in references:
        res.steps = run.steps()
    if "moving" in references:
        res.moving = run.moving()
    res.split, res.mpc_fallbacks = split.means(), split.fallbacks
    if "idle" in references:
        run.sim.set_target(run.home_w)
        res.idle = run.idle(idle_s)
    if "reach" in references:
        res.reach = run.reach()
    res.falls = len(sim.falls)
    sim.close()
    if "exp1" in references and policy is not None:
        soak = run_soak(policy, arm, "rough", exp1_minutes, "exp1", exp1_seed, progress=False,
                        mpc_config=mpc, base_feedback=base_feedback)  # fmt: skip
        res.exp1 = {"minutes": exp1_minutes, "seed": exp1_seed, "median_m": soak.ee_error_median_m,
                    "p90_m": soak.ee_error_p90_m, "falls": soak.falls}  # fmt: skip
        res.falls += soak.falls
    res.wall_s = time.perf_counter() - t_start
    return res


def summary_row(res: TrackingResult) -> dict:
    """The ``evals.csv`` columns of a tracking row (``lab.eval.evals_csv.log_tracking``)."""
    row: dict = {"track_commit": res.commit, "track_falls": res.falls}
    if res.steps:
        s = res.steps
        row |= {"track_settle_1cm_s": max(s["settle_1cm_s"]),
                "track_settle_3cm_s": max(s["settle_3cm_s"]),
                "track_final_m": round(max(s["final_m"]), 4)}  # fmt: skip
    for v, m in res.moving.items():
        row[f"track_moving_{v}_mean_m"] = round(m["mean_m"], 4)
        row[f"track_moving_{v}_p95_m"] = round(m["p95_m"], 4)
    if res.idle:
        row["track_idle_m_per_min"] = round(res.idle["drift_m_per_min"], 3)
        row["track_idle_deg_per_min"] = round(res.idle["drift_deg_per_min"], 2)
        row["track_idle_ee_m"] = round(res.idle["ee_mean_m"], 4)
    if res.reach:
        row["track_reach_s"] = res.reach["settle_3cm_s"]
    if res.exp1:
        row["track_exp1_median_m"] = round(res.exp1["median_m"], 4)
        row["track_exp1_p90_m"] = round(res.exp1["p90_m"], 4)
    for k, v in res.split.items():
        row[f"track_{k}"] = round(v, 4)
    return row


@dataclass
class TrackingArgs:
    """Measure how the end-effector follows its target in the app's loop."""

    policy: str = "ours"  # a Policy panel name, a checkpoint directory, or "stand"
    arm: str = "heavy"
    references: tuple[str, ...] = REFERENCES
    exp1_minutes: float = 2.0  # simulated minutes of Experiment 1 on rough ground
    exp1_seed: int = 0  # the reference's seed (the targets)
    idle_s: float = 60.0
    mpc: MpcConfig = field(default_factory=MpcConfig)  # the MPC's settings
    out: str | None = None  # also write the figures as JSON here
    log: bool = True  # append the row to the policy's run's evals.csv
    base_feedback: bool = True  # the arm's base-motion feedback (off: a comparison, not logged)


def main() -> None:
    import json

    import torch
    import tyro

    from lab.eval.evals_csv import log_tracking
    from lab.learning.manifest import available_policies
    from lab.learning.policy import LoadedPolicy, load_policy

    try:
        args = tyro.cli(TrackingArgs)  # MpcConfig checks its values
    except ValueError as e:
        raise SystemExit(f"invalid MPC setting: {e}") from None
    torch.set_num_threads(1)
    entries = available_policies()
    pol: LoadedPolicy | None = None
    try:
        if args.policy == "stand":
            pol = None
        elif args.policy in entries:
            pol = entries[args.policy].load()
        elif Path(args.policy).exists():
            pol = load_policy(args.policy)
        else:
            raise SystemExit(
                f"--policy {args.policy!r}: not a policy name ({['stand', *sorted(entries)]}) "
                "nor a checkpoint directory"
            )
        if not (args.exp1_minutes > 0 and math.isfinite(args.exp1_minutes)):
            raise ValueError(f"--exp1-minutes must be a positive number, got {args.exp1_minutes}")
        if not (1.0 <= args.idle_s <= 3600.0):
            raise ValueError(f"--idle-s must be in [1, 3600] s, got {args.idle_s}")
        res = run_tracking(pol, args.arm, args.references, args.mpc, args.exp1_minutes,
                           args.exp1_seed, args.idle_s, args.policy,
                           args.base_feedback)  # fmt: skip
    except ValueError as e:
        raise SystemExit(str(e)) from None
    print(res.table())
    if args.out:
        Path(args.out).write_text(json.dumps(asdict(res), indent=1))
        print(f"wrote {args.out}")
    if args.log and not args.base_feedback:
        print("not logged: a run without the base feedback is a comparison, not the loop's figures")
    elif args.log and pol is not None:
        written = log_tracking(summary_row(res), pol)
        print(f"appended to {written}" if written else "not logged: the policy has no training run")


if __name__ == "__main__":
    main()
