"""Benchmark: `HeightField.height_at` / `normal_at` throughput for a policy height scan.

Query batch: 1024 envs x 4 feet x 52 scan points (a 13 x 4 grid around each foot,
like a legged_gym-style height scan) on the default curriculum `TerrainGrid`. Prints
lookups per second; it asserts no timing.

Run: ``python -m lab.bench.terrain``
"""

from __future__ import annotations

import time

import numpy as np

from lab.terrain import HeightField, TerrainGrid


def _best_time(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main(num_envs: int = 1024, num_feet: int = 4, repeats: int = 20, seed: int = 0) -> None:
    """Times height and normal lookups of a (num_envs, num_feet, 52, 2) query on the grid."""
    grid = TerrainGrid(seed=seed)
    hf: HeightField = grid.heightfield
    rng = np.random.default_rng(seed)
    (x0, x1), (y0, y1) = hf.bounds_xy
    feet_xy = np.stack(
        [rng.uniform(x0, x1, (num_envs, num_feet)), rng.uniform(y0, y1, (num_envs, num_feet))],
        axis=-1,
    )  # (E, F, 2)
    sx, sy = np.meshgrid(np.linspace(-0.3, 0.3, 13), np.linspace(-0.1, 0.1, 4))
    scan_offsets = np.stack([sx.ravel(), sy.ravel()], axis=-1)  # (52, 2)
    query_xy = feet_xy[:, :, None, :] + scan_offsets  # (E, F, 52, 2)
    n = query_xy.size // 2

    t_height = _best_time(lambda: hf.height_at(query_xy), repeats)
    t_normal = _best_time(lambda: hf.normal_at(query_xy), repeats)
    print(f"terrain: {hf}")
    print(f"query: {num_envs} envs x {num_feet} feet x {len(scan_offsets)} points = {n} lookups")
    print(f"height_at: {t_height * 1e3:8.2f} ms/batch  {n / t_height / 1e6:7.1f} M lookups/s")
    print(f"normal_at: {t_normal * 1e3:8.2f} ms/batch  {n / t_normal / 1e6:7.1f} M lookups/s")


if __name__ == "__main__":
    main()
