"""The student variants' evaluation table: run what is missing, print what is logged.

    python -m lab.eval.students [--names ours instantaneous ...] [--run] [--soak-minutes 30]

For every shipped student (the manifest's entries whose policy is a student; ``decoded``
is ``ours`` deployed with its own decoded wrench) the table reads the figures logged in
its training run's ``evals.csv`` at the shipped iteration:

- the criteria of ``lab.eval.teacher``: rough-terrain survival (and its episodes; a
  rough-only rerun with more episodes, ``--rough-only``, replaces it), the
  largest mean flat tracking error over 0.1-0.5 m/s, diagonal / lateral contact
  agreement, and the announced / reactive / hidden push limits;
- rough-terrain survival against the teacher's (the shipped ``teacher``'s logged figure):
  a student's criterion is at most 3 points below it;
- the deployment soak of ``lab.eval.soak`` (heavy arm, ``rough``, Exp. 1 reference): falls
  per hour and the end-effector error at the end of each hold.

``--run`` first runs the missing ones, one after the other: ``lab.eval.teacher``'s
criteria (``--episodes`` rough episodes) for each variant that has none at its shipped
iteration, and a soak of ``--soak-minutes`` for each entry (``decoded`` included) without
one of that length. The push ratios ours : instantaneous and ours : no_wrench (the
paper's 170 % and 208 %) come from the announced push limits, per seed.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import tyro

from lab.learning.manifest import PolicyEntry, available_policies
from lab.learning.policy import LoadedPolicy

ROUGH_MARGIN = 0.03  # a student's rough survival may be this far below the teacher's


def _rows(policy: LoadedPolicy) -> tuple[list[dict], int] | None:
    from lab.eval.evals_csv import run_dir_of

    found = run_dir_of(policy)
    if found is None:
        return None
    run, it = found
    path = run / "evals.csv"
    if not path.is_file():
        return [], it
    with open(path, newline="") as f:
        return [r for r in csv.DictReader(f) if int(r["iteration"]) == it], it


def criteria_row(policy: LoadedPolicy) -> dict | None:
    """The last criteria row of ``policy``'s run at its iteration, None when there is none."""
    found = _rows(policy)
    rows = [r for r in (found[0] if found else []) if r.get("kind", "criteria") == "criteria"]
    return rows[-1] if rows else None


def rough_row(policy: LoadedPolicy) -> dict | None:
    """The row with the most rough-terrain episodes (criteria, or a rough-only rerun of
    ``lab.eval.teacher --rough-only``) of ``policy``'s run at its iteration; the last of
    equals. None when there is none."""
    found = _rows(policy)
    rows = [
        r
        for r in (found[0] if found else [])
        if r.get("kind", "criteria") in ("criteria", "rough") and r.get("rough_episodes")
    ]
    return max(reversed(rows), key=lambda r: int(r["rough_episodes"])) if rows else None


def soak_row(policy: LoadedPolicy, minutes: float) -> dict | None:
    """The last heavy / rough / exp1 soak row of at least ``minutes`` for ``policy``'s
    run, iteration and wrench input."""
    found = _rows(policy)
    for r in reversed(found[0] if found else []):
        if r.get("kind") != "soak":
            continue
        where = (r["soak_arm"], r["soak_scene"], r["soak_reference"])
        mode = r.get("soak_wrench_input") or "prediction"
        long = float(r["soak_minutes"]) >= minutes - 1e-9
        if where == ("heavy", "rough", "exp1") and long and mode == policy.wrench_input:
            return r
    return None


def students(names: list[str] | None = None) -> dict[str, PolicyEntry]:
    """The shipped student entries (``names``: these, in this order)."""
    entries = {n: e for n, e in available_policies().items() if not e.snapshot}
    if names:
        unknown = [n for n in names if n not in entries]
        if unknown:
            raise SystemExit(f"--names: {unknown} are not shipped; shipped: {sorted(entries)}")
        entries = {n: entries[n] for n in names}
    return {n: e for n, e in entries.items() if e.is_student}


def _f(r: dict | None, key: str, fmt: str = "{:.2f}") -> str:
    v = (r or {}).get(key, "")
    return fmt.format(float(v)) if v not in ("", None) else "-"


def table(entries: dict[str, PolicyEntry], soak_minutes: float) -> str:
    """The markdown table of the module docstring, then the push ratios."""
    teacher = available_policies().get("teacher")
    t_row = rough_row(teacher.load()) if teacher is not None else None
    t_rough = float(t_row["rough_no_fall"]) if t_row else float("nan")
    head = (
        "| policy | variant | seed | iteration | env steps | train min | rough no-fall (episodes)"
        " | vs teacher | flat err max m/s | diag / lateral | push ann / react / hidden N"
        f" | soak {soak_minutes:g} min falls/h | soak EE median / p90 mm | criteria |"
    )
    lines = [head, "|" + "---|" * 14]
    announced: dict[tuple[str, str], float] = {}
    for name, e in entries.items():
        pol = e.load()
        shipped = pol.config.get("shipped") or {}
        # the criteria run in the training env, which feeds the generator's prediction:
        # a decoded-wrench deployment has only its soak
        c = criteria_row(pol) if e.wrench_input == "prediction" else None
        if c is not None:
            key = (str(shipped.get("variant")), str(shipped.get("seed")))
            announced[key] = float(c["push_announced_N"])
            best = rough_row(pol) or c
            c = {**c, **{k: best[k] for k in ("rough_no_fall", "rough_episodes")}}
        lines.append(_table_row(name, shipped, c, soak_row(pol, soak_minutes), t_rough))
    lines.append("")
    margin = 100 * ROUGH_MARGIN
    lines.append(
        f"teacher rough no-fall: {t_rough:.2f}; a student may be {margin:.0f} points below"
    )
    lines += push_ratios(announced)
    return "\n".join(lines)


def _passes(c: dict | None, t_rough: float) -> str:
    """Whether criteria row ``c`` passes ("yes" / "no"; "-" without one): rough survival
    at most ``ROUGH_MARGIN`` below the teacher's ``t_rough``, tracking and trot."""
    if c is None:
        return "-"
    close = float(c["rough_no_fall"]) >= t_rough - ROUGH_MARGIN - 1e-9
    rest = all(c[k] == "1" for k in ("ok_tracking", "ok_trot"))
    return "yes" if close and rest else "no"


def _table_row(name: str, shipped: dict, c: dict | None, s: dict | None, t_rough: float) -> str:
    """One line of ``table``: the shipped record, criteria row ``c`` and soak row ``s``."""
    delta = f"{100 * (float(c['rough_no_fall']) - t_rough):+.0f} pt" if c else "-"
    ee = "-"
    if s is not None:
        ee = f"{1e3 * float(s['soak_ee_err_median_m']):.0f} / "
        ee += f"{1e3 * float(s['soak_ee_err_p90_m']):.0f}"
    wall = shipped.get("train_wall_s")
    wall_min = f"{wall / 60:.0f}" if wall else "-"
    modes = ("announced", "reactive", "hidden")
    push = " / ".join(_f(c, f"push_{m}_N", "{:.0f}") for m in modes)
    return (
        f"| {name} | {shipped.get('variant', '-')} | {shipped.get('seed', '-')} "
        f"| {shipped.get('iteration', -1) + 1} | {shipped.get('env_steps', '-')} "
        f"| {wall_min} "
        f"| {_f(c, 'rough_no_fall')} ({(c or {}).get('rough_episodes', '-')}) | {delta} "
        f"| {_f(c, 'track_err_max', '{:.3f}')} | {_f(c, 'diag')} / {_f(c, 'lateral')} "
        f"| {push} | {_f(s, 'soak_falls_per_hour', '{:.1f}')} | {ee} | {_passes(c, t_rough)} |"
    )


def push_ratios(announced: dict[tuple[str, str], float]) -> list[str]:
    """Lines "ours : other" of the announced push limits (``(variant, seed) -> N``): the
    ratio of the means, and its range over every pair of seeds."""
    ours = [v for (var, _), v in announced.items() if var == "ours"]
    lines = []
    for other in ("instantaneous", "no_wrench"):
        theirs = [v for (var, _), v in announced.items() if var == other]
        if not (ours and theirs and min(theirs) > 0):
            continue
        pairs = [100 * a / b for a in ours for b in theirs]
        lines.append(
            f"announced push, ours : {other} = {np.mean(ours):.0f} N : {np.mean(theirs):.0f} N"
            f" = {100 * np.mean(ours) / np.mean(theirs):.0f} % (seed pairs "
            f"{min(pairs):.0f}-{max(pairs):.0f} %)"
        )
    return lines


@dataclass
class StudentsArgs:
    """Evaluate the shipped student variants and print their table."""

    names: list[str] = field(default_factory=list)  # default: every shipped student
    run: bool = False  # run the missing criteria and soaks first
    episodes: int = 100  # rough-terrain episodes of the criteria
    soak_minutes: float = 30.0
    out: Path | None = None  # also write the table (markdown) here


def main() -> None:
    args = tyro.cli(StudentsArgs)
    torch.set_num_threads(1)
    entries = students(args.names or None)
    if args.run:
        from lab.eval.evals_csv import log_evaluation, log_soak
        from lab.eval.soak import run_soak
        from lab.eval.teacher import evaluate

        for name, e in entries.items():
            pol = e.load()
            if e.wrench_input == "prediction" and criteria_row(pol) is None:
                print(f"{name}: criteria ({args.episodes} rough episodes) ...", flush=True)
                log_evaluation(evaluate(pol, args.episodes), pol)
            if soak_row(pol, args.soak_minutes) is None:
                print(f"{name}: soak {args.soak_minutes:g} min heavy/rough ...", flush=True)
                res = run_soak(pol, "heavy", "rough", args.soak_minutes, progress=False)
                print(res.summary(), flush=True)
                log_soak(res, pol)
    out = table(entries, args.soak_minutes)
    print(out)
    if args.out is not None:
        args.out.write_text(out + "\n")


if __name__ == "__main__":
    main()
