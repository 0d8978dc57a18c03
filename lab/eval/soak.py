"""Deployment soak: the paper's Experiment 1 reference in the app's own loop (``AlmaSim``).

    python -m lab.eval.soak --policy teacher --arm heavy --scene rough --minutes 30

References (``--reference``):

- ``exp1`` (paper Experiment 1): every ``hold_s`` = 5 s a new end-effector target, uniform
  in a 3 x 3 m square centred on the spawn point, at a height U(0.6, 1.1) m above the
  ground under it. Targets beyond the arm's reach make the MPC walk the base.
- ``drag``: the target is swept back and forth across the square (y from -1.5 to +1.5 m
  and back, 1 s per sweep, 0.3 m ahead of the spawn point at 0.8 m), as a user dragging
  the gizmo to and fro.
- ``sine`` (paper Experiment 2): p = [0.5, 0.5 sin(t / 0.6), 1.1] m from the spawn point
  (the height above the ground under it), the arm swinging the end-effector from one side
  of the robot to the other; the base stays near the spawn point, as the target is in the
  arm's reach from there.

With ``push_n`` > 0, each hold also brings an unannounced push on the base: ``push_n``
newtons for ``PUSH_S`` = 0.5 s from the middle of the hold, horizontal, in a direction
drawn uniformly from its own generator (seeded by ``seed``, apart from the targets'), so
the base accelerates while the arm holds its target.

A **fall** is a base tilt above 60 degrees, a base lower than 0.25 m over the ground
under it (the training env's terminations) or a diverged simulation; the robot is then
reset to the spawn point and the soak goes on. Figures (``SoakResult``):

- falls per hour of simulated time, with the time of each fall;
- end-effector error at the end of each hold, |p_ee - p_target| against the asked
  target (median and 90th percentile; ``exp1`` only);
- mean |base tilt| (angle between the base z axis and the world z axis, degrees);
- mean roll / pitch rate magnitude |(w_x, w_y)| of the base (base frame, rad/s);
- mean base velocity tracking error |c_xy - v_xy| between the command the policy receives
  and the measured horizontal base velocity (heading frame, m/s), and the mean horizontal
  distance of the base from the spawn point (m);
- command reversals per minute: a component of the base command the policy receives
  counts a reversal each time it crosses from above +0.05 to below -0.05 (m/s or rad/s)
  or back; and the largest change of the command over 0.1 s (norm of (v_x, v_y), and
  |w_z|). Both are taken between resets: a reset zeroes the command, a jump that is not
  the controller's.

The row is appended to the policy's training run's ``evals.csv`` (``kind = soak``).
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import mujoco
import numpy as np
import torch
import tyro

from lab.control.mpc import MpcConfig
from lab.deploy.sim import AlmaSim
from lab.eval.command_stats import count_reversals, max_change
from lab.learning.policy import LoadedPolicy
from lab.paths import git_commit

REFERENCES = ("exp1", "drag", "sine")
SQUARE_HALF_M = 1.5
HEIGHT_RANGE_M = (0.6, 1.1)


@dataclass
class SoakResult:
    """Figures of one soak (see the module docstring)."""

    policy: str
    arm: str
    scene: str
    reference: str
    minutes: float
    falls: int
    fall_times_s: list[float]
    falls_per_hour: float
    ee_error_median_m: float
    ee_error_p90_m: float
    mean_tilt_deg: float
    mean_rollpitch_rate: float  # rad/s
    mean_vel_error: float  # m/s
    mean_base_drift_m: float
    reversals_per_min: float
    reversals_per_min_xyz: list[float]
    max_change_01s_lin: float  # m/s over 0.1 s
    max_change_01s_yaw: float  # rad/s over 0.1 s
    holds: int
    wall_s: float
    seed: int = 0  # the reference's (``exp1``: the targets')
    commit: str = "unknown"  # the code the soak ran from (``lab.paths.git_commit``, at its start)
    commands: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 3)))

    def summary(self) -> str:
        ee = "no holds"
        if self.holds:
            ee = (f"EE error at hold end median {1e3 * self.ee_error_median_m:.0f} mm, "
                  f"p90 {1e3 * self.ee_error_p90_m:.0f} mm")  # fmt: skip
        return (
            f"{self.policy} / {self.arm} / {self.scene} / {self.reference}, "
            f"{self.minutes:g} min: {self.falls} falls ({self.falls_per_hour:.1f}/h); "
            f"{ee}; mean tilt {self.mean_tilt_deg:.1f} deg, roll/pitch rate "
            f"{self.mean_rollpitch_rate:.3f} rad/s, velocity error {self.mean_vel_error:.3f} m/s; "
            f"command reversals {self.reversals_per_min:.1f}/min; largest change per 0.1 s "
            f"{self.max_change_01s_lin:.2f} m/s, {self.max_change_01s_yaw:.2f} rad/s"
        )


def _ground(sim: AlmaSim, xy: np.ndarray) -> float:
    return 0.0 if sim.terrain is None else float(sim.terrain.height_at(xy[None])[0])


def base_angular_velocity_b(sim: AlmaSim) -> np.ndarray:
    """The base's angular velocity (rad/s, base frame)."""
    twist = np.zeros(6)  # (angular, linear)
    mujoco.mj_objectVelocity(sim.model, sim.data, mujoco.mjtObj.mjOBJ_BODY,
                             sim.base_body, twist, 1)  # fmt: skip
    return twist[:3]


def _moving_target(sim: AlmaSim, reference: str, t: float, spawn_xy: np.ndarray) -> np.ndarray:
    """The target of the ``drag`` or ``sine`` reference at time ``t`` (module docstring)."""
    if reference == "drag":
        phase = (t % 2.0) / 1.0  # 0..2: out and back, 1 s each
        y = -SQUARE_HALF_M + 2.0 * SQUARE_HALF_M * (phase if phase <= 1.0 else 2.0 - phase)
        xy, height = np.array([0.3, y]), 0.8
    else:
        xy, height = spawn_xy + np.array([0.5, 0.5 * math.sin(t / 0.6)]), 1.1
    return np.array([*xy, _ground(sim, xy) + height])


class _Trace:
    """What a soak records at every policy step (``SoakResult``'s per-step figures)."""

    def __init__(self, n_steps: int, spawn_xy: np.ndarray) -> None:
        self.spawn_xy = spawn_xy
        self.commands = np.zeros((n_steps, 3))
        self.tilt = np.zeros(n_steps)
        self.rate_rp, self.vel_err = np.zeros(n_steps), np.zeros(n_steps)
        self.drift = np.zeros(n_steps)
        self.resets: list[int] = []  # steps at which the robot was reset after a fall

    def pieces(self) -> list[np.ndarray]:
        """The command trace split at the resets: a reset sets the command to zero, a jump
        that is the reset's, not the controller's."""
        cuts = [0, *self.resets, len(self.commands)]
        return [self.commands[a:b] for a, b in itertools.pairwise(cuts) if b > a]

    def record(self, k: int, sim: AlmaSim) -> None:
        self.commands[k] = sim.command
        self.tilt[k] = sim.tilt_deg
        w = base_angular_velocity_b(sim)
        self.rate_rp[k] = math.hypot(w[0], w[1])
        self.vel_err[k] = float(np.linalg.norm(sim.command[:2] - sim.base_twist_heading()[:2]))
        self.drift[k] = float(np.linalg.norm(sim.base_frame()[0][:2] - self.spawn_xy))

    def figures(self, minutes: float, policy_dt: float) -> dict:
        """``SoakResult``'s fields that come from the trace."""
        pieces = self.pieces()
        rev = np.sum([count_reversals(c) for c in pieces], axis=0)
        lin, yaw = np.max([max_change(c, policy_dt) for c in pieces], axis=0)
        return {
            "mean_tilt_deg": float(self.tilt.mean()),
            "mean_rollpitch_rate": float(self.rate_rp.mean()),
            "mean_vel_error": float(self.vel_err.mean()),
            "mean_base_drift_m": float(self.drift.mean()),
            "reversals_per_min": float(rev.sum() / minutes),
            "reversals_per_min_xyz": (rev / minutes).round(2).tolist(),
            "max_change_01s_lin": float(lin),
            "max_change_01s_yaw": float(yaw),
            "commands": self.commands,
        }


def _deploy(sim: AlmaSim, policy: str | LoadedPolicy) -> str:
    """Put ``policy`` (a Policy panel name or a loaded one) on ``sim``; its name."""
    if isinstance(policy, LoadedPolicy):
        name = str(policy.path) + ("" if policy.wrench_input == "prediction" else " (decoded)")
        sim.use_policy(policy, name)
        return name
    sim.set_policy(policy)
    return policy


def run_soak(
    policy: str | LoadedPolicy,
    arm: str = "heavy",
    scene: str = "rough",
    minutes: float = 30.0,
    reference: str = "exp1",
    seed: int = 0,
    hold_s: float = 5.0,
    progress: bool = True,
    payload_kg: float = 0.0,
    mpc_config: MpcConfig | None = None,
    push_n: float = 0.0,
    base_feedback: bool = True,
) -> SoakResult:
    """A soak (module docstring): ``payload_kg`` hidden at the end-effector, ``mpc_config``
    the MPC's (None: the app's), ``push_n`` each hold's push (0: none), ``base_feedback``
    the arm's (``AlmaSim``)."""
    _check(reference, minutes, hold_s, push_n)
    from tqdm import tqdm

    commit = git_commit(short=True)  # before the run: what it runs, not what changed since
    sim = AlmaSim(arm=arm, scene=scene, mpc_config=mpc_config, base_feedback=base_feedback)
    name = _deploy(sim, policy)
    if payload_kg:
        sim.set_payload(payload_kg)
    spawn_xy = sim.base_frame()[0][:2].copy()
    rng = np.random.default_rng(seed)
    push_rng = np.random.default_rng([seed, 1])  # the pushes' directions, apart from the targets
    policy_dt = sim.model.opt.timestep * sim.decimation
    n_steps = round(60.0 * minutes / policy_dt)
    hold_steps = round(hold_s / policy_dt)
    trace = _Trace(n_steps, spawn_xy)
    fall_times: list[float] = []
    ee_err: list[float] = []
    target = None
    t0 = time.perf_counter()
    bar = tqdm(total=n_steps, desc=f"soak {arm}/{scene}", unit="step", mininterval=2.0,
               disable=not progress)  # fmt: skip
    for k in range(n_steps):
        t = k * policy_dt
        if reference != "exp1":
            sim.set_target(target := _moving_target(sim, reference, t, spawn_xy))
        elif k % hold_steps == 0:
            if target is not None and k > 0:
                ee_err.append(float(np.linalg.norm(sim.ee_w - target)))
            target = _exp1_target(sim, rng)
        if push_n > 0.0 and k % hold_steps == hold_steps // 2:
            _push(sim, push_n, push_rng)
        sim.step(sim.decimation)
        trace.record(k, sim)
        if sim.falls:  # counted by the sim (its Sim tab shows the same)
            fall_times.append(round(t, 2))
            trace.resets.append(k + 1)
            sim.reset()
            if target is not None:
                sim.set_target(target)
        bar.update(1)
        if k % 500 == 0:
            bar.set_postfix(falls=len(fall_times))
    bar.close()
    if reference == "exp1" and target is not None:
        ee_err.append(float(np.linalg.norm(sim.ee_w - target)))
    err = np.asarray(ee_err) if ee_err else np.full(1, np.nan)
    return SoakResult(
        policy=name,
        arm=arm,
        scene=scene,
        reference=reference,
        minutes=minutes,
        falls=len(fall_times),
        fall_times_s=fall_times,
        falls_per_hour=len(fall_times) * 60.0 / minutes,
        ee_error_median_m=float(np.median(err)),
        ee_error_p90_m=float(np.percentile(err, 90)),
        holds=len(ee_err),
        wall_s=time.perf_counter() - t0,
        seed=seed,
        commit=commit,
        **trace.figures(minutes, policy_dt),
    )


PUSH_S = 0.5  # s, each hold's push (``push_n``)


def _exp1_target(sim: AlmaSim, rng: np.random.Generator) -> np.ndarray:
    """Set and return Experiment 1's next target (module docstring)."""
    xy = rng.uniform(-SQUARE_HALF_M, SQUARE_HALF_M, 2)
    target = np.array([*xy, _ground(sim, xy) + rng.uniform(*HEIGHT_RANGE_M)])
    sim.set_target(target)
    return target


def _push(sim: AlmaSim, force_n: float, rng: np.random.Generator) -> None:
    """An unannounced horizontal push of ``force_n`` for ``PUSH_S``, its heading drawn
    from ``rng``."""
    a = rng.uniform(0.0, 2.0 * math.pi)
    sim.start_push(force_n * np.array([math.cos(a), math.sin(a), 0.0]), PUSH_S)


def _check(reference: str, minutes: float, hold_s: float, push_n: float = 0.0) -> None:
    if reference not in REFERENCES:
        raise ValueError(f"unknown reference {reference!r}; valid: {list(REFERENCES)}")
    if not (minutes > 0.0 and math.isfinite(minutes)):
        raise ValueError(f"minutes must be a positive number; got {minutes!r}")
    if not hold_s > 0.0:
        raise ValueError(f"hold_s must be > 0; got {hold_s!r}")
    if not 0.0 <= push_n <= 1000.0:
        raise ValueError(f"push_n must be in [0, 1000] N; got {push_n!r}")


@dataclass
class SoakArgs:
    """Run a reference (by default Experiment 1's) in the app's loop and count falls."""

    policy: str = "ours"  # a name from the Policy panel or a checkpoint directory
    arm: str = "heavy"
    scene: str = "rough"
    minutes: float = 30.0  # simulated
    reference: Literal["exp1", "drag", "sine"] = "exp1"
    seed: int = 0
    log: bool = True  # append the row to the policy's run's evals.csv


def main() -> None:
    args = tyro.cli(SoakArgs)
    torch.set_num_threads(1)
    from lab.eval.evals_csv import log_soak
    from lab.learning.manifest import available_policies
    from lab.learning.policy import load_policy

    entries = available_policies()
    try:
        if args.policy in entries:
            loaded = entries[args.policy].load()
            pol: str | LoadedPolicy = loaded
        elif Path(args.policy).exists():
            pol = loaded = load_policy(args.policy)
        else:
            raise SystemExit(
                f"--policy {args.policy!r}: not a policy name ({sorted(entries)}) "
                "nor a checkpoint directory"
            )
        res = run_soak(pol, args.arm, args.scene, args.minutes, args.reference, args.seed)
    except ValueError as e:
        raise SystemExit(str(e)) from None
    print(res.summary())
    if res.fall_times_s:
        print("falls at (s):", ", ".join(f"{t:.1f}" for t in res.fall_times_s))
    print(f"wall-clock {res.wall_s:.0f} s ({60 * res.minutes / res.wall_s:.1f}x real time)")
    if args.log:
        out = log_soak(res, loaded)
        print(f"appended to {out}" if out else "not logged: the policy has no training run")


if __name__ == "__main__":
    main()
