"""Training CLI: ``python -m lab.train teacher --run-name NAME [--no-wrench-obs] ...``.

Runs rsl-rl-lib PPO on ``LocomotionEnv`` with a progress bar (stderr), TensorBoard logs
and rsl-rl's verbose iteration report in ``runs/<run>/`` (git-ignored), and a resumable
checkpoint ``policies/runs/<run>/latest.pt`` (committed) every ``--save-interval``
iterations, next to ``config.json`` (the resolved env + runner config, observation layout,
command line, commit) and ``progress.csv`` (one row per iteration). Rerunning the same
command resumes from ``latest.pt``; the env's curriculum levels travel in the checkpoint.
A resumed run continues the optimisation exactly, but not the env's random streams, which
restart from ``seed + iteration``.

Started by ``torchrun --nproc-per-node N -m lab.train ...`` the run is data-parallel
(``lab.learning.distributed``): every process steps ``--num-envs`` envs of its own seed,
the ranks' gradients and normaliser statistics are pooled, and rank 0 alone writes the
checkpoint, ``config.json``, ``progress.csv`` (env steps summed over the ranks) and the
logs. Each checkpoint records the world size and the ranks' weight spread, which is 0 when
they are in step. Resuming is the same command.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import math
import os
import shlex
import shutil
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import cast

import numpy as np
import tyro

from lab.arrays import like, to_numpy
from lab.learning.progress import ProgressWriter
from lab.learning.run_args import (
    StudentArgs,
    TeacherArgs,
    check_run_args,
    env_config,
    run_rewards,
)
from lab.paths import git_commit


def _branch(source: Path, progress: Path, copy_rows: bool = True) -> dict:
    """Load the checkpoint a branched run starts from and (``copy_rows``) copy its run's
    progress and evaluation rows up to that checkpoint into the new run's directory."""
    import torch

    if source.is_dir():
        source = source / "latest.pt"
    if not source.is_file():
        raise SystemExit(f"--init-from: no checkpoint at {source} (a run directory or .pt)")
    try:
        saved = torch.load(source, weights_only=False, map_location="cpu")
        it = int(saved["iter"])
    except Exception as exc:
        raise SystemExit(f"--init-from: {source} is not a training checkpoint ({exc})") from exc
    if not copy_rows:
        return saved
    rows = source.parent / "progress.csv"
    if rows.exists():  # trimmed to the checkpoint like any resumed run's, below
        shutil.copyfile(rows, progress)
    evals = source.parent / "evals.csv"  # the ancestors' evaluations (lab.eval.teacher)
    if evals.exists():
        with open(evals, newline="") as f:
            table = list(csv.reader(f))
        keep = table[:1] + [r for r in table[1:] if r and int(r[0]) <= it + 1]
        with open(progress.parent / "evals.csv", "w", newline="") as f:
            csv.writer(f).writerows(keep)
    return saved


def _restore_env(env, infos: dict) -> None:
    """Curriculum levels saved with a checkpoint, back into a new env."""
    levels = infos.get("env_levels")
    if levels is not None and len(levels) == env.num_envs:
        env.level[:] = like(env.level, np.asarray(levels))
    wl = np.asarray(infos.get("wrench_level", []), dtype=float)
    if wl.ndim == 0 or wl.shape == tuple(env.wrench_level.shape):  # a scalar in older ones
        env.wrench_level[:] = like(env.wrench_level, wl)


def _student_teacher(args: StudentArgs):
    """The teacher of a student run, after checking the run's numbers (SystemExit on bad
    flags or a checkpoint that is not a PPO teacher)."""
    from lab.learning.policy import PolicyLoadError, load_policy

    if args.num_envs < 1 or args.iterations < 1 or args.save_interval < 1:
        raise SystemExit("--num-envs, --iterations and --save-interval must be >= 1")
    check_run_args(args)
    try:
        teacher = load_policy(args.teacher)
    except PolicyLoadError as e:
        raise SystemExit(f"--teacher: {e}") from None
    if teacher.config.get("kind") != "teacher":
        raise SystemExit(f"--teacher: {teacher.path} is not a PPO teacher checkpoint")
    return teacher


def build_student(args: StudentArgs, start_it: int, saved: dict | None, log_dir: str, teacher=None):
    """The env and rsl-rl ``DistillationRunner`` of a student run (``_train``'s ``build``):
    the student ``args.variant`` distilled from ``args.teacher`` (``teacher``: that policy
    already loaded), weights restored from ``saved`` when resuming, else the head and
    proprioceptive normaliser from the teacher."""
    import torch
    from rsl_rl.runners import DistillationRunner

    from lab.envs.locomotion.env import LocomotionEnv
    from lab.learning.distributed import World, distributed_runner
    from lab.learning.models import EncodedMLPModel
    from lab.learning.student import TwoStreamStudent, student_train_cfg

    world = World.from_env()
    teacher = teacher if teacher is not None else _student_teacher(args)
    teacher_state = torch.load(teacher.path, weights_only=False, map_location="cpu")
    t_env = teacher.config.get("env") or {}
    t_wrench = t_env.get("wrench") or {}
    t_inertia = (t_env.get("randomization") or {}).get("base_inertia_add", (0.0, 0.0, 0.0))
    seed = world.seed_of(args.seed + start_it)
    env_cfg = env_config(
        args,
        seed,
        float(t_wrench.get("step_pushes", 0.0)),
        (float(t_inertia[0]), float(t_inertia[1]), float(t_inertia[2])),
    )
    if args.variant == "no_unobserved":
        env_cfg.wrench.unobserved = False
    torch.manual_seed(seed)
    env = LocomotionEnv(env_cfg)
    cfg = student_train_cfg(
        args.variant,
        teacher.config["runner"],
        args.steps_per_env,
        args.save_interval,
        distill=args.distill,
    )
    runner = distributed_runner(DistillationRunner)(
        env, cfg, log_dir=log_dir, device=world.device(args.device)
    )
    if saved is not None:
        runner.alg.load(saved, None, strict=True)
        runner.current_learning_iteration = start_it
        _restore_env(env, saved.get("infos") or {})
    else:
        runner.alg.load({"actor_state_dict": teacher_state["actor_state_dict"]}, None, True)
        student = cast(TwoStreamStudent, runner.alg.student)
        student.init_from_teacher(cast(EncodedMLPModel, runner.alg.teacher))
        levels = (teacher_state.get("infos") or {}).get("env_levels")
        if levels is not None and len(levels) == env.num_envs:
            env.level[:] = like(env.level, np.asarray(levels))  # the teacher's terrain
        env.wrench_level[:] = 1.0
    extra = {"teacher": str(teacher.path), "teacher_iteration": teacher.iteration}
    return env, env_cfg, cfg, runner, extra


def train_student(args: StudentArgs) -> Path:
    teacher = _student_teacher(args)  # bad flags fail before the run's directories are made
    return _train(args, "student", lambda *a: build_student(args, *a, teacher=teacher))


def train_teacher(args: TeacherArgs) -> Path:
    import torch
    from rsl_rl.runners import OnPolicyRunner

    from lab.envs.locomotion.config import check_base_inertia
    from lab.envs.locomotion.env import LocomotionEnv
    from lab.learning.distributed import World, distributed_runner
    from lab.learning.teacher import teacher_train_cfg

    world = World.from_env()
    if args.num_envs < 1 or args.iterations < 1 or args.save_interval < 1:
        raise SystemExit("--num-envs, --iterations and --save-interval must be >= 1")
    check_run_args(args)
    if args.step_pushes < 0:
        raise SystemExit(f"--step-pushes must be >= 0 (pushes per second); got {args.step_pushes}")
    rewards = run_rewards(args)
    bad = {k: v for k, v in dataclasses.asdict(rewards).items()
           if not isinstance(v, bool) and not math.isfinite(v)}  # fmt: skip
    if bad:
        raise SystemExit(f"--rewards: every weight must be a finite number, got {bad}")
    try:
        check_base_inertia(args.base_inertia)
    except ValueError as e:
        raise SystemExit(f"--base-inertia: {e}") from None

    def build(start_it: int, saved: dict | None, log_dir: str):
        seed = world.seed_of(args.seed + start_it)
        env_cfg = env_config(args, seed, args.step_pushes, args.base_inertia)
        env_cfg.rewards = dataclasses.replace(rewards)
        if args.commands == "held":
            env_cfg.commands.changing_prob = 0.0
        torch.manual_seed(seed)
        env = LocomotionEnv(env_cfg)
        train_cfg = teacher_train_cfg(args.wrench_obs, args.steps_per_env, args.save_interval,
                                      ppo=args.ppo)  # fmt: skip
        runner = distributed_runner(OnPolicyRunner)(
            env, train_cfg, log_dir=log_dir, device=world.device(args.device)
        )
        if saved is not None:
            runner.alg.load(saved, None, strict=True)
            runner.current_learning_iteration = start_it
            _restore_env(env, saved.get("infos") or {})
        return env, env_cfg, train_cfg, runner, {}

    return _train(args, "teacher", build)


def _start(args, progress: Path, main_rank: bool) -> tuple[int, dict | None]:
    """(first iteration, saved checkpoint or None): resume from ``latest.pt`` with
    ``--resume``, branch from ``--init-from``, or start afresh."""
    import torch

    latest = args.policies_dir / args.run_name / "latest.pt"
    if args.resume and latest.exists():
        saved = torch.load(latest, weights_only=False, map_location="cpu")
        return int(saved["iter"]) + 1, saved
    if getattr(args, "init_from", None) is not None:
        saved = _branch(args.init_from, progress, copy_rows=main_rank)
        return int(saved["iter"]) + 1, saved
    return 0, None


def _quiet(runner, logfile) -> Callable[[], None]:
    """One TensorBoard writer for the whole run, opened now (rank 0's; rsl-rl gives the
    others none): the runner's per-``learn`` init and stop of the writer, and its own
    checkpointing, become no-ops (the loop saves). Returns the writer's stop."""
    with contextlib.redirect_stdout(logfile):
        runner.logger.init_logging_writer()
    stop_writer = runner.logger.stop_logging_writer
    runner.logger.init_logging_writer = lambda: None  # type: ignore[method-assign]
    runner.logger.stop_logging_writer = lambda: None  # type: ignore[method-assign]
    runner.save = lambda path, infos=None: None  # type: ignore[method-assign]
    return stop_writer


class _Checkpoints:
    """``latest.pt`` of a run: the algorithm's state, the iteration, the curricula's
    levels and the episode buffers (rank 0 writes it, atomically); ``check_ranks``
    records the ranks' weight spread and rollout reward sums before each save."""

    def __init__(self, latest: Path, runner, env, world, env_steps: int) -> None:
        self.latest, self.runner, self.env, self.world = latest, runner, env, world
        self.env_steps = env_steps
        self.it = 0  # the iteration the run has reached
        self.ranks: dict = {"world_size": world.size}

    def check_ranks(self) -> None:
        """Collective: every rank calls it."""
        from lab.learning import distributed as dist

        if self.world.distributed:
            self.ranks["weight_spread"] = dist.weight_spread(dist.modules_of(self.runner.alg))
            rewards = getattr(self.runner.alg.storage, "rewards", None)
            total = float(rewards.sum()) if rewards is not None else float("nan")
            self.ranks["rollout_reward_sum"] = dist.gather_floats(total)
        if self.ranks.get("weight_spread", 0.0) != 0.0:
            raise RuntimeError(
                f"ranks out of step: weights differ by up to {self.ranks['weight_spread']:.3g}"
            )

    def save(self, it: int) -> None:
        import torch

        if not self.world.is_main:
            return
        runner, env = self.runner, self.env
        d = runner.alg.save()
        d["iter"] = it
        d["infos"] = {
            "env_levels": to_numpy(env.level),
            "wrench_level": to_numpy(env.wrench_level),
            "env_steps": self.env_steps,
            # the last 100 episodes' returns and lengths, so a resumed run's curves do not
            # dip while the buffers refill with the first (short, fallen) episodes
            "reward_buffer": list(runner.logger.rewbuffer),
            "length_buffer": list(runner.logger.lenbuffer),
            "ranks": dict(self.ranks),
        }
        tmp = self.latest.with_suffix(".tmp")
        torch.save(d, tmp)
        os.replace(tmp, self.latest)


def _iterate(args, runner, env, ckpt: _Checkpoints, progress_rows: ProgressWriter | None,
             logfile, steps_per_it: int, bar) -> int:  # fmt: skip
    """Learn one iteration at a time up to ``args.iterations`` (or ``max_minutes``),
    writing a progress row each and a checkpoint every ``save_interval``; the iteration
    reached (``ckpt.it`` follows it, for an interrupted run)."""
    from lab.learning import distributed as dist

    t0 = time.time()
    wall0 = progress_rows.wall0 if progress_rows is not None else 0.0
    it = ckpt.it
    while it < args.iterations:
        t_it = time.time()
        with contextlib.redirect_stdout(logfile):
            runner.learn(num_learning_iterations=1)
        it = ckpt.it = runner.current_learning_iteration + 1
        runner.current_learning_iteration = it
        ckpt.env_steps += steps_per_it
        fps = steps_per_it / max(time.time() - t_it, 1e-9)
        if progress_rows is not None:
            wall = wall0 + time.time() - t0
            progress_rows.row(it, ckpt.env_steps, wall, runner, env, fps, bar)
        out_of_time = args.max_minutes > 0 and time.time() - t0 > 60.0 * args.max_minutes
        stop = dist.agree(out_of_time)  # rank 0's clock decides for all
        if it % args.save_interval == 0 or it >= args.iterations or stop:
            ckpt.check_ranks()
            ckpt.save(it - 1)
            if progress_rows is not None:
                progress_rows.flush()
            logfile.flush()
        if stop:
            break
    return it


def _write_config(path: Path, args, kind: str, extra: dict, world, env, env_cfg,
                  train_cfg) -> None:  # fmt: skip
    """The run's ``config.json``: what was trained (``kind``, the builder's ``extra``), the
    arguments, the env's and the runner's configurations, the observation layout, the
    command line and the code's commit, so that the checkpoint can be loaded and played."""
    config = {
        "kind": kind,
        **extra,
        # the env as resolved is "env"; the nested settings as given are not repeated here
        "args": {k: str(v) for k, v in dataclasses.asdict(args).items() if k != "env"},
        "world_size": world.size,
        "env": env_cfg.to_dict(),
        "runner": train_cfg,
        "observation_layout": env.observation_layout(),
        "command": _command_line(kind, world),
        "commit": git_commit(),
    }
    path.write_text(json.dumps(config, indent=1, default=str))


def _train(args, kind: str, build) -> Path:
    """The training loop shared by teachers and students: resume or branch, config.json,
    progress bar and ``progress.csv``, TensorBoard, checkpoints every ``save_interval``
    and on SIGTERM / Ctrl-C. ``build(start_it, saved, log_dir) -> (env, env_cfg,
    runner_cfg, runner, extra_config)`` makes the env and the rsl-rl runner (weights restored from
    ``saved`` when resuming). Under torchrun every rank runs this loop in step; rank 0
    alone writes files."""
    import torch
    from tqdm import tqdm

    from lab.learning import distributed as dist

    torch.set_num_threads(1)
    world = dist.World.from_env()
    main_rank = world.is_main
    ckpt_dir = args.policies_dir / args.run_name
    latest = ckpt_dir / "latest.pt"
    log_dir = args.log_dir / args.run_name
    if main_rank:
        ckpt_dir.mkdir(parents=True, exist_ok=True)
        log_dir.mkdir(parents=True, exist_ok=True)
    progress = ckpt_dir / "progress.csv"
    start_it, saved = _start(args, progress, main_rank)
    if start_it >= args.iterations:
        if main_rank:
            print(f"{args.run_name}: already at iteration {start_it} >= {args.iterations}")
        return latest

    env, env_cfg, train_cfg, runner, extra = build(start_it, saved, str(log_dir))
    if saved is not None:
        infos = saved.get("infos") or {}
        runner.logger.rewbuffer.extend(infos.get("reward_buffer", []))
        runner.logger.lenbuffer.extend(infos.get("length_buffer", []))
    steps_per_it = world.size * args.num_envs * args.steps_per_env  # over all ranks
    if main_rank:
        _write_config(ckpt_dir / "config.json", args, kind, extra, world, env, env_cfg, train_cfg)

    logfile = open(log_dir / "train.log" if main_rank else os.devnull, "a")
    stop_writer = _quiet(runner, logfile)
    progress_rows = ProgressWriter(progress, start_it) if main_rank else None
    ckpt = _Checkpoints(latest, runner, env, world, start_it * steps_per_it)
    ckpt.it = start_it
    bar = tqdm(
        total=args.iterations, initial=start_it, desc=args.run_name, file=sys.stderr,
        disable=not main_rank,
    )  # fmt: skip

    def on_term(signum, frame):  # `kill` saves like Ctrl-C does
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    try:
        _iterate(args, runner, env, ckpt, progress_rows, logfile, steps_per_it, bar)
    except KeyboardInterrupt:
        if main_rank:
            print("\ninterrupted: saving", file=sys.stderr)
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second kill must not cut the save
        ckpt.save(ckpt.it - 1)  # the last completed iteration
        if progress_rows is not None:
            progress_rows.close()
        bar.close()
        stop_writer()
        logfile.close()
        dist.shutdown()
    return latest


def _command_line(kind: str, world) -> str:
    """The command that started (and resumes) the run, torchrun's launcher included."""
    launcher = f"torchrun --nproc-per-node {world.size}" if world.distributed else "python"
    return f"{launcher} -m lab.train {kind} " + shlex.join(sys.argv[2:])


def main() -> None:
    try:
        cmd = tyro.extras.subcommand_cli_from_dict({"teacher": TeacherArgs, "student": StudentArgs})
    except ValueError as e:  # a nested setting out of its range (its dataclass says which)
        raise SystemExit(f"error: {e}") from None
    if isinstance(cmd, TeacherArgs):
        train_teacher(cmd)
    elif isinstance(cmd, StudentArgs):
        train_student(cmd)


if __name__ == "__main__":
    main()
