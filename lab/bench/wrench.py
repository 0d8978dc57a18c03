"""Benchmark: wrench sequence generator throughput (paper Sec. III-C).

Times one policy step of the generator for N envs as the training env uses it:
``step()`` + ``predictions_base(R)`` (N, 5, 6) + ``unobserved_base(a, alpha)`` (N, 6), and
prints env-steps/s and generator calls/s. Pure numpy, one thread of the machine it runs on.

    python -m lab.bench.wrench [--num-envs 1024] [--steps 2000] [--seed 0]
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import tyro

from lab.wrench import WrenchGeneratorConfig, WrenchSequenceGenerator


def _random_rotations(rng: np.random.Generator, num: int) -> np.ndarray:
    """(num, 3, 3) rotation matrices from uniformly random unit quaternions."""
    q = rng.standard_normal((num, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def run(num_envs: int = 1024, steps: int = 2000, seed: int = 0) -> float:
    """Return generator calls per second (one call = step + predictions_base + unobserved)."""
    rng = np.random.default_rng(seed)
    gen = WrenchSequenceGenerator(WrenchGeneratorConfig(), num_envs, rng)
    R_world_base = _random_rotations(rng, num_envs)  # (N, 3, 3)
    lin_acc_base = rng.normal(0.0, 2.0, (num_envs, 3))  # (N, 3) m/s^2
    ang_acc_base = rng.normal(0.0, 5.0, (num_envs, 3))  # (N, 3) rad/s^2
    for _ in range(50):  # warm-up
        gen.step()
        gen.predictions_base(R_world_base)
        gen.unobserved_base(lin_acc_base, ang_acc_base)
    t0 = time.perf_counter()
    for _ in range(steps):
        gen.step()
        gen.predictions_base(R_world_base)
        gen.unobserved_base(lin_acc_base, ang_acc_base)
    elapsed = time.perf_counter() - t0
    calls_per_s = steps / elapsed
    print(
        f"wrench generator, N={num_envs}: {calls_per_s:,.0f} calls/s "
        f"({1e6 / calls_per_s:.1f} us per call, {calls_per_s * num_envs / 1e6:.2f} M env-steps/s)"
    )
    return calls_per_s


@dataclass
class WrenchBenchArgs:
    """Wrench sequence generator throughput."""

    num_envs: int = 1024
    steps: int = 2000  # timed generator calls
    seed: int = 0


def main() -> None:
    args = tyro.cli(WrenchBenchArgs)
    run(args.num_envs, args.steps, args.seed)


if __name__ == "__main__":
    main()
