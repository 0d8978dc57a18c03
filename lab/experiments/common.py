"""What every experiment shares: its settings, parallel jobs, the shipped policies it
picks, and the seed statistics of its figures.

An experiment is a function ``run(ctx) -> dict`` of an ``ExperimentContext``; the dict
goes into its result file (``lab.experiments.results``). Jobs (one policy / seed /
setting each) run in worker processes of one torch thread each, every job seeded by its
own arguments, so a result depends only on the seeds and not on how many workers ran it.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lab.paths import POLICIES_DIR, RESULTS_DIR


@dataclass
class ExperimentContext:
    """The settings an experiment runs with."""

    quick: bool = False  # a short version (CI): fewer seeds, minutes and steps
    seeds: list[int] = field(default_factory=list)  # policy seeds to use (empty: all shipped)
    policies: list[str] = field(default_factory=list)  # variants to use (empty: the paper's)
    workers: int = 2
    out: Path = RESULTS_DIR
    progress: bool = True


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)


def run_jobs(
    fn: Callable[..., Any], jobs: Sequence[tuple], ctx: ExperimentContext, desc: str
) -> list[Any]:
    """``[fn(*job) for job in jobs]``, in worker processes (``ctx.workers``; 1: here), in
    job order, with a progress bar over finished jobs."""
    from tqdm import tqdm

    bar = tqdm(total=len(jobs), desc=desc, unit="job", disable=not ctx.progress, leave=False)
    if ctx.workers <= 1 or len(jobs) <= 1:
        out = []
        for job in jobs:
            out.append(fn(*job))
            bar.update(1)
        bar.close()
        return out
    results: list[Any] = [None] * len(jobs)
    spawn = mp.get_context("spawn")  # no forked MuJoCo / torch state
    with ProcessPoolExecutor(min(ctx.workers, len(jobs)), spawn, _init_worker) as pool:
        futures = {pool.submit(fn, *job): i for i, job in enumerate(jobs)}
        for f in as_completed(futures):
            results[futures[f]] = f.result()
            bar.update(1)
    bar.close()
    return results


@dataclass(frozen=True)
class Shipped:
    """A shipped policy as the experiments pick it."""

    name: str
    variant: str  # the training variant ("ours", ...; "teacher" for PPO teachers)
    seed: int
    wrench_input: str  # "prediction" or "decoded"


def shipped_policies(root: Path = POLICIES_DIR) -> list[Shipped]:
    """Every shipped manifest entry, with the variant and seed its run recorded."""
    from lab.learning.manifest import available_policies

    out = []
    for name, e in available_policies(root).items():
        c = {} if e.snapshot else e.read_config()
        if not c:
            continue
        s = c.get("shipped") or {}
        variant = str(s.get("variant") or (c.get("args") or {}).get("variant") or c.get("kind"))
        seed = s.get("seed", (c.get("args") or {}).get("seed", 0))
        out.append(Shipped(name, variant, int(seed or 0), e.wrench_input))
    return out


def pick(
    ctx: ExperimentContext, variants: Sequence[str], wrench_input: str = "prediction"
) -> list[Shipped]:
    """The shipped policies of ``variants`` (``ctx.policies`` narrows them) at
    ``ctx.seeds`` (empty: every seed shipped; ``--quick``: seed 0 only), in the order of
    ``variants`` then seed."""
    want = [v for v in variants if not ctx.policies or v in ctx.policies]
    seeds = ctx.seeds or ([0] if ctx.quick else None)
    shipped = shipped_policies()
    got = [
        p
        for p in shipped
        if p.variant in want
        and p.wrench_input == wrench_input
        and (seeds is None or p.seed in seeds)
    ]
    missing = [v for v in want if not any(p.variant == v for p in got)]
    if missing:
        raise ValueError(
            f"no shipped policy of variant(s) {missing} at seeds {seeds or 'any'}; "
            f"shipped: {sorted((p.variant, p.seed) for p in shipped)}"
        )
    return sorted(got, key=lambda p: (want.index(p.variant), p.seed))


def spread(values: Sequence[float]) -> dict[str, float]:
    """Mean, min, max and count of ``values`` (over seeds): what the findings compare
    and the plots draw as a bar with whiskers."""
    import numpy as np

    x = np.asarray(values, dtype=float)
    return {"mean": float(x.mean()), "min": float(x.min()), "max": float(x.max()), "n": int(x.size)}


def by_variant(rows: Sequence[dict], key: str) -> dict[str, dict[str, float]]:
    """The ``spread`` of ``key`` over the rows of each ``row["variant"]``."""
    return {
        v: spread([r[key] for r in rows if r["variant"] == v])
        for v in dict.fromkeys(r["variant"] for r in rows)
    }
