"""Distillation speed: one iteration's wall-clock split into its parts, and the student's
inference cost per control step.

    python -m lab.bench.student [--variant ours] [--num-envs 256] [--iterations 3]

An iteration of ``lab.train student`` collects ``steps_per_env`` steps of every env with
the student acting (DAgger) and then updates the student by truncated back-propagation
through time. The parts, timed inside rsl-rl's own loop on the run's own env and runner
(``lab.train.build_student``):

- ``env``: ``LocomotionEnv.step`` (physics, terrain, wrench generator, observations);
- ``teacher labels``: the teacher's forward pass on every step;
- ``student acting``: the student's forward pass on every step (both recurrent streams);
- ``update``: the loss of every stored step and its backward passes;
- ``other``: what is left (storage, bookkeeping).

Inference: one forward pass of the student for one robot, as the app's controller calls
it at 50 Hz (median of ``--inference-calls``), with one torch thread: through the training
module, and through the frozen TorchScript step that ``load_policy`` deploys.
"""

from __future__ import annotations

import contextlib
import copy
import io
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
import tyro

from lab.learning.policy import LoadedPolicy, script_student
from lab.train import StudentArgs, build_student


@dataclass
class BenchArgs:
    """Time distillation iterations and student inference."""

    variant: Literal[
        "ours", "current_prediction", "instantaneous", "no_wrench", "no_unobserved"
    ] = "ours"
    num_envs: int = 256
    steps_per_env: int = 24
    iterations: int = 3  # timed, after one warm-up iteration
    inference_calls: int = 500


class _Timer:
    def __init__(self) -> None:
        self.s = 0.0

    def wrap(self, fn):
        def timed(*a, **kw):
            t0 = time.perf_counter()
            try:
                return fn(*a, **kw)
            finally:
                self.s += time.perf_counter() - t0

        return timed


def main() -> None:
    args = tyro.cli(BenchArgs)
    if args.num_envs < 1 or args.iterations < 1 or args.inference_calls < 1:
        raise SystemExit("--num-envs, --iterations and --inference-calls must be >= 1")
    torch.set_num_threads(1)
    run = StudentArgs(variant=args.variant, num_envs=args.num_envs, iterations=1 + args.iterations,
                      steps_per_env=args.steps_per_env)  # fmt: skip
    with tempfile.TemporaryDirectory() as log_dir:
        with contextlib.redirect_stdout(io.StringIO()):  # rsl-rl prints models and reports
            env, _, _, runner, _ = build_student(run, 0, None, log_dir)
            runner.learn(num_learning_iterations=1)  # warm-up (allocations, first episodes)
        alg = runner.alg
        timers = {k: _Timer() for k in ("env", "teacher", "act", "update")}
        env.step = timers["env"].wrap(env.step)
        alg.teacher.forward = timers["teacher"].wrap(alg.teacher.forward)
        alg.act = timers["act"].wrap(alg.act)
        alg.update = timers["update"].wrap(alg.update)
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):
            runner.learn(num_learning_iterations=args.iterations)
        total = (time.perf_counter() - t0) / args.iterations
    per = {k: t.s / args.iterations for k, t in timers.items()}
    parts = {
        "env": per["env"],
        "teacher labels": per["teacher"],
        "student acting": per["act"] - per["teacher"],
        "update (TBPTT)": per["update"],
    }
    parts["other"] = total - sum(parts.values())
    steps = args.num_envs * args.steps_per_env
    print("(torch threads 1; other processes on the cores are not accounted for)")
    print(f"student {args.variant}: {args.num_envs} envs x {args.steps_per_env} steps, "
          f"{total:.2f} s per iteration, {steps / total:.0f} env steps/s")  # fmt: skip
    for k, v in parts.items():
        print(f"  {k:16s} {v:6.2f} s  {100 * v / total:5.1f} %")

    student = copy.deepcopy(alg.student).eval()
    one = env.get_observations()[0:1].clone()
    layout = {str(g): [(str(g), int(one[str(g)].shape[-1]))] for g in one.keys()}
    policy = LoadedPolicy(student, list(student.obs_groups), layout, {}, Path("bench"))
    deployed = script_student(policy)  # what load_policy gives the app
    for label, fn in (("training module", student), ("deployed (frozen TorchScript)", deployed)):
        ts = _time_calls(fn, one, args.inference_calls)
        print(f"inference, one robot, {label}: median {1e3 * np.median(ts):.3f} ms, "
              f"p99 {1e3 * np.percentile(ts, 99):.3f} ms per control step")  # fmt: skip


def _time_calls(fn, obs, n: int) -> np.ndarray:
    """Seconds per call of ``fn(obs)`` after 20 warm-up calls (its recurrent state runs on)."""
    with torch.inference_mode():
        for _ in range(20):
            fn(obs)
        ts = np.empty(n)
        for i in range(n):
            t0 = time.perf_counter()
            fn(obs)
            ts[i] = time.perf_counter() - t0
    return ts


if __name__ == "__main__":
    main()
