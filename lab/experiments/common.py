"""What every experiment shares: its settings, parallel jobs, and its result file.

An experiment is a function ``run(ctx) -> dict`` of an ``ExperimentContext``. Its
``results/NAME/result.json`` holds ``{"experiment", "command", "commit", "quick", "seeds",
"policies" (each policy's manifest entry and ``shipped`` record), "results", "wall_s"}``;
its plots go beside it. Jobs (one policy / seed / setting each) run in worker processes of
one torch thread each, every job seeded by its own arguments, so a result depends only on
the seeds and not on how many workers ran it.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lab.paths import POLICIES_DIR, RESULTS_DIR, git_commit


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


def manifest_entries(names: Sequence[str]) -> dict[str, dict]:
    """The manifest entry of each policy name, with its ``shipped`` record."""
    manifest = json.loads((POLICIES_DIR / "manifest.json").read_text())
    out = {}
    for n in names:
        if n not in manifest:
            raise ValueError(f"policy {n!r} is not shipped; shipped: {sorted(manifest)}")
        entry = dict(manifest[n])
        cfg = POLICIES_DIR / entry["path"] / "config.json"
        shipped = json.loads(cfg.read_text()).get("shipped", {}) if cfg.is_file() else {}
        entry["shipped"] = {k: v for k, v in shipped.items() if k != "evaluation"}
        out[n] = entry
    return out


def _finite(x: Any) -> Any:
    """``x`` with every non-finite float (NaN, inf) as None: plain JSON."""
    import math

    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_result(
    name: str, ctx: ExperimentContext, policies: Sequence[str], results: dict, wall_s: float
) -> Path:
    """Write ``results/NAME/result.json`` (module docstring); returns its path."""
    d = ctx.out / name
    d.mkdir(parents=True, exist_ok=True)
    doc = {
        "experiment": name,
        "command": "python -m lab.experiments " + " ".join(sys.argv[1:]),
        "commit": git_commit(),
        "quick": ctx.quick,
        "seeds": ctx.seeds,
        "policies": manifest_entries(policies),
        "results": _finite(results),
        "wall_s": round(wall_s, 1),
    }
    path = d / "result.json"
    path.write_text(json.dumps(doc, indent=1, default=float, allow_nan=False) + "\n")
    return path


def read_result(name: str, root: Path = RESULTS_DIR) -> dict | None:
    path = root / name / "result.json"
    return json.loads(path.read_text()) if path.is_file() else None


class Timer:
    def __init__(self) -> None:
        self.t0 = time.perf_counter()

    @property
    def s(self) -> float:
        return time.perf_counter() - self.t0


@dataclass(frozen=True)
class Shipped:
    """A shipped policy as the experiments pick it."""

    name: str
    variant: str  # the training variant ("ours", ...; "teacher" for PPO teachers)
    seed: int
    wrench_input: str  # "prediction" or "decoded"


def shipped_policies(root: Path = POLICIES_DIR) -> list[Shipped]:
    """Every manifest entry, with the variant and seed its run recorded."""
    manifest = json.loads((root / "manifest.json").read_text())
    out = []
    for name, e in manifest.items():
        cfg = root / e["path"] / "config.json"
        if not cfg.is_file():
            continue
        c = json.loads(cfg.read_text())
        s = c.get("shipped") or {}
        variant = str(s.get("variant") or (c.get("args") or {}).get("variant") or c.get("kind"))
        seed = s.get("seed", (c.get("args") or {}).get("seed", 0))
        out.append(Shipped(name, variant, int(seed or 0), e.get("wrench_input", "prediction")))
    return out


def pick(
    ctx: ExperimentContext, variants: Sequence[str], wrench_input: str = "prediction"
) -> list[Shipped]:
    """The shipped policies of ``variants`` (``ctx.policies`` narrows them) at
    ``ctx.seeds`` (empty: every seed shipped; ``--quick``: seed 0 only), in the order of
    ``variants`` then seed."""
    want = [v for v in variants if not ctx.policies or v in ctx.policies]
    seeds = ctx.seeds or ([0] if ctx.quick else None)
    got = [
        p
        for p in shipped_policies()
        if p.variant in want
        and p.wrench_input == wrench_input
        and (seeds is None or p.seed in seeds)
    ]
    missing = [v for v in want if not any(p.variant == v for p in got)]
    if missing:
        raise ValueError(
            f"no shipped policy of variant(s) {missing} at seeds {seeds or 'any'}; "
            f"shipped: {sorted((p.variant, p.seed) for p in shipped_policies())}"
        )
    return sorted(got, key=lambda p: (want.index(p.variant), p.seed))


def by_variant(rows: Sequence[dict], key: str) -> dict[str, dict[str, float]]:
    """Mean, min, max and count of ``key`` over the rows of each ``row["variant"]``."""
    import numpy as np

    out: dict[str, dict[str, float]] = {}
    for v in dict.fromkeys(r["variant"] for r in rows):
        x = np.array([r[key] for r in rows if r["variant"] == v], dtype=float)
        out[v] = {
            "mean": float(x.mean()),
            "min": float(x.min()),
            "max": float(x.max()),
            "n": int(x.size),
        }
    return out
