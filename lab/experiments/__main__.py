"""``python -m lab.experiments NAME|all [--quick] [--seeds ...] [--policies ...]``, or
``python -m lab.experiments report`` to regenerate ``REPORT.md`` from the result files
alone."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import torch
import tyro

from lab.experiments import EXPERIMENTS
from lab.experiments.common import ExperimentContext
from lab.experiments.report import write_report
from lab.experiments.results import write_result
from lab.paths import QUICK_RESULTS_DIR, RESULTS_DIR

Name = Literal[
    "all",
    "report",
    "teacher_curves",
    "ee_random",
    "ee_sine",
    "arm_configs",
    "push",
    "decoded",
    "mismatch",
    "occlusion",
    "ee_disturbance",
    "tasks",
]


@dataclass
class ExperimentsArgs:
    """Run one of the paper's experiments (or all) and regenerate results/REPORT.md."""

    name: tyro.conf.Positional[Name]
    quick: bool = False  # the short version: seed 0 only, fewer minutes and steps
    seeds: list[int] = field(default_factory=list)  # policy seeds (default: every shipped)
    policies: list[str] = field(default_factory=list)  # narrow to these variants
    workers: int = 2  # parallel processes
    # where results and REPORT.md go (default: results/, or runs/experiments_quick/ with
    # --quick; a quick run never writes into results/)
    out: Path | None = None
    # recompute every job; by default the jobs finished by an earlier (stopped) run of
    # the same experiment, policies and settings are reused from OUT/NAME/jobs
    fresh: bool = False


def output_dir(quick: bool, out: Path | None) -> Path:
    """Where a run writes: ``out``, or by default ``RESULTS_DIR`` (a full run) or
    ``QUICK_RESULTS_DIR`` (a quick one). Raises ValueError for a quick run into
    ``RESULTS_DIR``: its short numbers would replace the full run's."""
    if out is None:
        return QUICK_RESULTS_DIR if quick else RESULTS_DIR
    if quick and out.resolve() == RESULTS_DIR.resolve():
        raise ValueError(
            f"--quick with --out {out}: a quick run never replaces the full results in "
            f"{RESULTS_DIR}; leave --out out (it writes to {QUICK_RESULTS_DIR}) or name "
            "another folder"
        )
    return out


def main() -> None:
    args = tyro.cli(ExperimentsArgs)
    torch.set_num_threads(1)
    if args.workers < 1:
        raise SystemExit(f"--workers must be >= 1; got {args.workers}")
    try:
        out = output_dir(args.quick, args.out)
    except ValueError as e:
        raise SystemExit(str(e)) from None
    ctx = ExperimentContext(
        args.quick, list(args.seeds), list(args.policies), args.workers, out, fresh=args.fresh
    )
    if args.name == "report":
        print(f"report: {write_report(out)}")
        return
    names = list(EXPERIMENTS) if args.name == "all" else [args.name]
    assert set(names) <= set(EXPERIMENTS), "Name and EXPERIMENTS disagree"
    for name in names:
        exp = EXPERIMENTS[name]
        print(f"{name}: {exp.title} ...", flush=True)
        t0 = time.perf_counter()
        try:
            res = exp.run(ctx)
        except ValueError as e:
            raise SystemExit(f"{name}: {e}") from None
        pols = sorted({r["policy"] for r in res.get("rows", []) if "policy" in r})
        wall_s = time.perf_counter() - t0
        jobs = ctx.reused.get(name)
        if jobs and jobs["reused"]:
            at = ", ".join(jobs["commits"])
            print(f"  reused {jobs['reused']} of {jobs['reused'] + jobs['computed']} jobs "
                  f"from {out / name / 'jobs'} (job code {jobs['code']}, commits {at}; "
                  "--fresh recomputes them)", flush=True)  # fmt: skip
        path = write_result(name, ctx, pols, res, wall_s)
        exp.plot(res, path.parent / "plot.png")
        for f in exp.findings(res):
            print(f"  {f.verdict:>10}: {f.claim}: {f.ours} (paper: {f.paper or '-'})")
        print(f"  -> {path} ({wall_s / 60:.1f} min)", flush=True)
        write_report(out)
    print(f"report: {out / 'REPORT.md'}")


if __name__ == "__main__":
    main()
