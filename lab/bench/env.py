"""Benchmark: locomotion env throughput and PPO update time (prints figures, asserts none).

    python -m lab.bench.env [--envs 256] [--steps 100] [--policy policies/runs/<run>]
                            [--run <run>] [--backend warp --device cpu]

Policy steps per second (observation + reward computation included) for 1 and 2 MuJoCo
threads on flat ground (plane) and on the rough curriculum grid, with the env's terms on
numpy arrays and on torch tensors (``arrays``), with random actions (what PPO sees at
initialisation) and, when ``--policy`` is given, with that teacher's deterministic actions
(what a trained run sees). ``--backend warp`` adds the same rows on MuJoCo Warp
(``--device``; its CPU device runs the kernels on one thread; on CUDA the terms run on
tensors on the GPU) beside MuJoCo C's, in one run. Then the time of one PPO update for the
teacher network at the given env count. ``--run`` first prints the training wall-clock
at which that run first met each success criterion, from the evaluations
``lab.eval.teacher`` appended to its ``evals.csv``. Numbers depend on what else runs on the machine:
run it on an idle one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
import tyro


def _env(
    n: int, threads: int, mode: str, backend: str = "mujoco", arrays: str = "numpy",
    device: str = "cpu",
):  # fmt: skip
    from lab.envs.locomotion.config import make_env_config
    from lab.envs.locomotion.env import LocomotionEnv

    cfg = make_env_config(num_envs=n, num_threads=threads, backend=backend)
    cfg.terrain.mode = mode
    cfg.arrays, cfg.sim_device = arrays, device
    return LocomotionEnv(cfg)


def steps_per_second(env, steps: int, act) -> float:
    obs = env.get_observations()
    for _ in range(10):  # warm up
        obs, *_ = env.step(act(obs))
    t = time.perf_counter()
    for _ in range(steps):
        obs, *_ = env.step(act(obs))
    return steps * env.num_envs / (time.perf_counter() - t)


def time_to_criteria(run: str) -> None:
    """Print when ``run`` first met each success criterion (from its ``evals.csv``)."""
    import csv

    from lab.learning.manifest import POLICIES_DIR

    path = POLICIES_DIR / "runs" / run / "evals.csv"
    if not path.is_file():
        print(f"{path}: no evaluations yet (python -m lab.eval.teacher --policy {path.parent})")
        return
    with open(path, newline="") as f:
        rows = sorted(csv.DictReader(f), key=lambda r: int(r["iteration"]))
    print(f"training wall-clock to the success criteria, {run} ({len(rows)} evaluations):")
    for c in ("rough", "tracking", "trot", "push", "all"):
        hit = [r for r in rows if r[f"ok_{c}"] == "1"]
        if hit:
            r = hit[0]
            steps, hours = int(r["env_steps"]) / 1e6, float(r["train_wall_s"]) / 3600
            print(f"  {c:9s} first met at iteration {r['iteration']} ({steps:.1f}M env steps, "
                  f"{hours:.2f} h of training)")  # fmt: skip
        else:
            last = rows[-1]
            print(f"  {c:9s} not met by iteration {last['iteration']} "
                  f"({float(last['train_wall_s']) / 3600:.2f} h)")  # fmt: skip


@dataclass
class EnvBenchArgs:
    """Locomotion env + PPO benchmark."""

    envs: int = 256
    steps: int = 100  # timed policy steps per configuration
    policy: str = ""  # a run directory or checkpoint
    run: str = ""  # print when this run met the criteria
    backend: Literal["mujoco", "warp"] = "mujoco"  # warp: MuJoCo Warp beside MuJoCo C
    device: Literal["cpu", "cuda"] = "cpu"  # of the warp backend


def main() -> None:
    args = tyro.cli(EnvBenchArgs)
    if args.run:
        time_to_criteria(args.run)
    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(0)

    def random_act(obs):
        return 0.6 * torch.randn(args.envs, 16, generator=gen).to(obs.device or "cpu")

    print(f"env policy steps/s, {args.envs} envs, {args.steps} steps each")
    # (backend, MuJoCo threads, terms on, device)
    configs = [("mujoco", t, a, "cpu") for t in (1, 2) for a in ("numpy", "torch")]
    if args.backend == "warp":
        if args.device == "cuda":
            configs.append(("warp", 1, "torch", "cuda"))
        else:
            configs += [("warp", 1, a, "cpu") for a in ("numpy", "torch")]
    elif args.device != "cpu":
        raise SystemExit("--device cuda needs --backend warp: MuJoCo C steps on the CPU")
    for mode in ("plane", "grid"):
        for backend, threads, arrays, device in configs:
            env = _env(args.envs, threads, mode, backend, arrays, device)
            where = f"threads={threads}" if backend == "mujoco" else f"warp/{device}"
            rows = [("random actions", random_act)]
            if args.policy and device == "cpu":  # the loaded policy acts on the CPU
                from lab.learning.policy import load_policy

                pol = load_policy(args.policy)
                rows.append(("teacher", lambda obs, pol=pol: pol(obs)))
            for label, act in rows:
                sps = steps_per_second(env, args.steps, act)
                print(f"  {mode:5s} {backend:6s} {where:10s} {arrays:5s} {label:15s} "
                      f"{sps:9.0f} steps/s")  # fmt: skip

    from rsl_rl.runners import OnPolicyRunner

    from lab.learning.teacher import teacher_train_cfg

    env = _env(args.envs, 1, "plane")
    runner = OnPolicyRunner(env, teacher_train_cfg(), log_dir=None)
    update = runner.alg.update
    upd_times: list[float] = []

    def timed_update():
        t = time.perf_counter()
        out = update()
        upd_times.append(time.perf_counter() - t)
        return out

    runner.alg.update = timed_update  # type: ignore[method-assign]
    times = []
    for _ in range(3):
        t = time.perf_counter()
        runner.learn(num_learning_iterations=1)
        times.append(time.perf_counter() - t)
    n = runner.cfg["num_steps_per_env"] * args.envs
    print(
        f"PPO iteration ({n} samples, plane): {np.median(times):.2f} s, "
        f"of which the update {np.median(upd_times):.2f} s"
    )


if __name__ == "__main__":
    main()
