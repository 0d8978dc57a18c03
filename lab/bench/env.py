"""Benchmark: locomotion env throughput and PPO update time (prints figures, asserts none).

    python -m lab.bench.env [--envs 256] [--steps 100] [--policy policies/runs/<run>/latest.pt]

Policy steps per second (observation + reward computation included) for 1 and 2 MuJoCo
threads on flat ground (plane) and on the rough curriculum grid, with random actions
(what PPO sees at initialisation) and, when ``--policy`` is given, with that teacher's
deterministic actions (what a trained run sees). Then the time of one PPO update for the
teacher network at the given env count. Numbers depend on what else runs on the machine:
run it on an idle one.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch


def _env(n: int, threads: int, mode: str):
    from lab.envs.locomotion.config import make_env_config
    from lab.envs.locomotion.env import LocomotionEnv

    cfg = make_env_config(num_envs=n, num_threads=threads)
    cfg.terrain.mode = mode
    return LocomotionEnv(cfg)


def steps_per_second(env, steps: int, act) -> float:
    obs = env.get_observations()
    for _ in range(10):  # warm up
        obs, *_ = env.step(act(obs))
    t = time.perf_counter()
    for _ in range(steps):
        obs, *_ = env.step(act(obs))
    return steps * env.num_envs / (time.perf_counter() - t)


def load_policy(path: str, env):
    from rsl_rl.runners import OnPolicyRunner

    from lab.learning.teacher import teacher_train_cfg

    ckpt = torch.load(path, weights_only=False, map_location="cpu")
    wrench = "wrench" in path and "nowrench" not in path
    runner = OnPolicyRunner(env, teacher_train_cfg(wrench_obs=wrench), log_dir=None)
    runner.alg.load(ckpt, {"actor": True}, strict=True)
    return runner.get_inference_policy()


def main() -> None:
    p = argparse.ArgumentParser(description="locomotion env + PPO benchmark")
    p.add_argument("--envs", type=int, default=256)
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--policy", type=str, default="")
    args = p.parse_args()
    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(0)

    def random_act(obs):
        return 0.6 * torch.randn(args.envs, 16, generator=gen)

    print(f"env policy steps/s, {args.envs} envs, {args.steps} steps each")
    for mode in ("plane", "grid"):
        for threads in (1, 2):
            env = _env(args.envs, threads, mode)
            rows = [("random actions", random_act)]
            if args.policy:
                pol = load_policy(args.policy, env)
                rows.append(("teacher", lambda obs, pol=pol: pol(obs).detach()))
            for label, act in rows:
                sps = steps_per_second(env, args.steps, act)
                print(f"  {mode:5s} threads={threads} {label:15s} {sps:9.0f} steps/s")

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
