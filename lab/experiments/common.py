"""What every experiment shares: its settings, parallel jobs, the shipped policies it
picks, and the seed statistics of its figures.

An experiment is a function ``run(ctx) -> dict`` of an ``ExperimentContext``; the dict
goes into its result file (``lab.experiments.results``). Jobs (one policy / seed /
setting each) run in worker processes of one torch thread each, every job seeded by its
own arguments, so a result depends only on the seeds and not on how many workers ran it.

Finished jobs are kept: each one's result goes to ``out/NAME/jobs/KEY.json`` the moment it
ends, keyed by the job function, its arguments, a digest of the files and manifest
entries of the shipped policies its arguments name (``policies_digest``) and a hash of the
code a job computes with (``lab.paths.experiment_code``: the deployed loop, the envs, the
learning code and the experiments' own modules, not the viewer or the reporting), with
the commit it ran at. A later run of the same experiment reuses them, so a long run that
was stopped goes on where it was, across commits that change none of that code;
retraining one policy reruns only the jobs that name it, and a change to the simulation
code reruns every job. ``fresh`` recomputes every job anyway.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lab.paths import POLICIES_DIR, RESULTS_DIR, experiment_code, git_commit


@dataclass
class ExperimentContext:
    """The settings an experiment runs with."""

    quick: bool = False  # a short version (CI): fewer seeds, minutes and steps
    seeds: list[int] = field(default_factory=list)  # policy seeds to use (empty: all shipped)
    policies: list[str] = field(default_factory=list)  # variants to use (empty: the paper's)
    workers: int = 2
    out: Path = RESULTS_DIR
    progress: bool = True
    fresh: bool = False  # recompute every job instead of reusing finished ones
    # filled by run_jobs: per experiment, how many jobs were reused and their commits
    reused: dict[str, dict[str, Any]] = field(default_factory=dict)


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)


def policies_digest(root: Path = POLICIES_DIR, names: Iterable[str] | None = None) -> str:
    """SHA-256 over the manifest entry and the files of each shipped (not snapshot) policy
    in ``names`` (names that are not shipped policies are ignored; None: every shipped
    policy). It changes whenever one of those policies is retrained or re-shipped, and
    only then."""
    from lab.learning.manifest import available_policies, read_manifest

    entries, manifest = available_policies(root), read_manifest(root)
    picked = sorted(entries if names is None else set(names) & set(entries))
    h = hashlib.sha256()
    for name in picked:
        e = entries[name]
        if e.snapshot:
            continue
        h.update(json.dumps({name: manifest.get(name)}, sort_keys=True).encode())
        d = e.path if e.path.is_dir() else e.path.parent
        for f in sorted(d.iterdir()):
            if f.is_file():
                h.update(f"{name}/{f.name}".encode())
                h.update(f.read_bytes())
    return h.hexdigest()


def job_policies(job: tuple) -> tuple[str, ...]:
    """The arguments of ``job`` that can name a policy (its strings), sorted."""
    return tuple(sorted({a for a in job if isinstance(a, str)}))


def job_key(fn: Callable[..., Any], job: tuple, digest: str, code: str) -> tuple[str, dict]:
    """The cache key of ``fn(*job)`` and what it is made of (``digest``: the policies',
    ``code``: ``experiment_code``)."""
    what = {"fn": f"{fn.__module__}.{fn.__qualname__}", "job": list(job), "policies": digest,
            "code": code}  # fmt: skip
    text = json.dumps(what, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:20], what


def _plain(x: Any) -> Any:
    """``x`` as it reads back from JSON (tuples as lists, numpy scalars as floats), so a
    reused result and a fresh one are the same object."""
    return json.loads(json.dumps(x, default=float))


class JobCache:
    """``out/NAME/jobs``: one JSON file per finished job (module docstring); ``root`` the
    shipped policies the jobs name."""

    def __init__(self, directory: Path, root: Path = POLICIES_DIR) -> None:
        self.dir, self.root = directory, root
        self.code = experiment_code()
        self._digests: dict[tuple[str, ...], str] = {}

    def digest(self, job: tuple) -> str:
        """``policies_digest`` of the policies ``job`` names (computed once per set)."""
        names = job_policies(job)
        if names not in self._digests:
            self._digests[names] = policies_digest(self.root, names)
        return self._digests[names]

    def _path(self, key: str) -> Path:
        return self.dir / f"{key}.json"

    def get(self, fn: Callable[..., Any], job: tuple) -> dict | None:
        """The stored record of ``fn(*job)`` ({"result", "commit", ...}), None when there
        is none or it is unreadable (then the job runs again)."""
        key, what = job_key(fn, job, self.digest(job), self.code)
        try:
            doc = json.loads(self._path(key).read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(doc, dict) or doc.get("key") != what or "result" not in doc:
            return None
        return doc

    def put(self, fn: Callable[..., Any], job: tuple, result: Any, wall_s: float) -> None:
        key, what = job_key(fn, job, self.digest(job), self.code)
        self.dir.mkdir(parents=True, exist_ok=True)
        doc = {"key": what, "commit": git_commit(), "wall_s": round(wall_s, 1),
               "result": result}  # fmt: skip
        tmp = self._path(key).with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps(doc, indent=1, default=float) + "\n")
        os.replace(tmp, self._path(key))  # a killed run leaves no half-written job


def _timed(fn: Callable[..., Any], job: tuple) -> tuple[Any, float]:
    t0 = time.perf_counter()
    res = fn(*job)
    return res, time.perf_counter() - t0


def run_jobs(
    fn: Callable[..., Any], jobs: Sequence[tuple], ctx: ExperimentContext, desc: str
) -> list[Any]:
    """``[fn(*job) for job in jobs]``, in worker processes (``ctx.workers``; 1: here), in
    job order, with a progress bar over finished jobs. ``desc`` is the experiment's name:
    finished jobs are stored in and reused from ``ctx.out / desc / "jobs"`` (module
    docstring); ``ctx.reused[desc]`` says how many were reused, and at which commits."""
    from tqdm import tqdm

    cache = JobCache(ctx.out / desc / "jobs")
    results: list[Any] = [None] * len(jobs)
    todo: list[int] = []
    commits: set[str] = set()
    for i, job in enumerate(jobs):
        doc = None if ctx.fresh else cache.get(fn, job)
        if doc is None:
            todo.append(i)
        else:
            results[i] = doc["result"]
            commits.add(str(doc.get("commit")))
    info = ctx.reused.setdefault(desc, {"reused": 0, "computed": 0, "commits": []})
    info["reused"] += len(jobs) - len(todo)
    info["computed"] += len(todo)
    info["commits"] = sorted(set(info["commits"]) | commits)
    info["code"] = cache.code  # every job, reused or computed, ran this code
    bar = tqdm(total=len(jobs), desc=desc, unit="job", disable=not ctx.progress, leave=False)
    bar.update(len(jobs) - len(todo))

    def done(i: int, res: Any, wall_s: float) -> None:
        results[i] = _plain(res)
        cache.put(fn, jobs[i], results[i], wall_s)
        bar.update(1)

    if ctx.workers <= 1 or len(todo) <= 1:
        for i in todo:
            done(i, *_timed(fn, jobs[i]))
        bar.close()
        return results
    spawn = mp.get_context("spawn")  # no forked MuJoCo / torch state
    with ProcessPoolExecutor(min(ctx.workers, len(todo)), spawn, _init_worker) as pool:
        futures = {pool.submit(_timed, fn, jobs[i]): i for i in todo}
        for f in as_completed(futures):
            done(futures[f], *f.result())
    bar.close()
    return results


@dataclass(frozen=True)
class Shipped:
    """A shipped policy as the experiments pick it."""

    name: str
    variant: str  # the training variant ("ours", ...; "teacher" for PPO teachers)
    seed: int
    wrench_input: str  # "prediction" or "decoded"
    teacher: str = ""  # a student's: the directory of the teacher it was distilled from


PAPER_TEACHER = "teacher"  # the shipped teacher every compared student is distilled from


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
        teacher = Path(str(c["teacher"])).parent.name if c.get("teacher") else ""
        out.append(Shipped(name, variant, int(seed or 0), e.wrench_input, teacher))
    return out


def pick(
    ctx: ExperimentContext, variants: Sequence[str], wrench_input: str = "prediction"
) -> list[Shipped]:
    """The shipped policies of ``variants`` (``ctx.policies`` narrows them) at
    ``ctx.seeds`` (empty: every seed shipped; ``--quick``: seed 0 only), in the order of
    ``variants`` then seed. Students count only when distilled from the shipped
    ``teacher`` (``PAPER_TEACHER``): the seeds of a variant differ in their seed alone."""
    want = [v for v in variants if not ctx.policies or v in ctx.policies]
    seeds = ctx.seeds or ([0] if ctx.quick else None)
    shipped = [p for p in shipped_policies() if p.teacher in ("", PAPER_TEACHER)]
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


def spread(values: Sequence[float]) -> dict:
    """Mean, min, max, count and the values themselves (over seeds, in order): what the
    findings compare (``lab.experiments.stats``) and the plots draw as a bar with
    whiskers."""
    import numpy as np

    x = np.asarray(values, dtype=float)
    return {"mean": float(x.mean()), "min": float(x.min()), "max": float(x.max()),
            "n": int(x.size), "values": x.tolist()}  # fmt: skip


def by_variant(rows: Sequence[dict], key: str) -> dict[str, dict]:
    """The ``spread`` of ``key`` over the rows of each ``row["variant"]``."""
    return {
        v: spread([r[key] for r in rows if r["variant"] == v])
        for v in dict.fromkeys(r["variant"] for r in rows)
    }
