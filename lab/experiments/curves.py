"""Teacher training with and without the wrench observation (paper Sec. IV-A, Fig. 8).

Reads the ``progress.csv`` of the teacher runs of ``PAIRS`` (the same seed with and without
``o_w``, ``BUDGET`` PPO iterations each) and reports, per group, the iterations
each run needs to reach each criterion of ``CRITERIA`` on the running mean over
``SMOOTH`` iterations (mean and range over seeds; a run that never gets there counts as
not reaching it), and the final smoothed values at the budget. Training is not part of the
experiment: a pair counts once both of its runs have ``BUDGET`` iterations; until then it
is listed under ``incomplete`` with the command that trains (or resumes) each run.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lab.experiments.common import ExperimentContext
from lab.experiments.findings import Finding, ci_text, judge
from lab.experiments.plotting import pyplot, save
from lab.experiments.stats import combine

BUDGET = 1300  # PPO iterations per run
SMOOTH = 25
PAIRS = {
    1: ("teacher_wrench_s1", "teacher_nowrench_s1"),
    2: ("teacher_wrench_s2", "teacher_nowrench_s2"),
    3: ("teacher_wrench_s3", "teacher_nowrench_s3"),
}
GROUPS = ("with o_w", "without o_w")
CRITERIA = {"level": 4.0, "wrench_level": 0.6, "mean_reward": 35.0}
LABELS = {
    "level": "terrain level",
    "wrench_level": "wrench curriculum level",
    "mean_reward": "mean episode reward",
}


def train_command(run: str) -> str:
    seed = run.rsplit("_s", 1)[1]
    flag = " --no-wrench-obs" if "nowrench" in run else ""
    return (
        f"python -m lab.train teacher --run-name {run}{flag} --seed {seed} "
        f"--iterations {BUDGET} --commands held"
    )


def _curve(run: str, key: str) -> np.ndarray:
    from lab.eval.plot_training import read_progress, running_mean

    p = read_progress(run)
    return np.asarray(running_mean(p[key][:BUDGET], SMOOTH), dtype=float)


def run(ctx: ExperimentContext) -> dict:
    from lab.eval.plot_training import read_progress
    from lab.paths import RUNS_DIR

    done: dict[str, int] = {}  # iterations each run has logged
    for r in (r for pair in PAIRS.values() for r in pair):
        csv = RUNS_DIR / r / "progress.csv"
        done[r] = len(read_progress(r).get("iteration", [])) if csv.is_file() else 0
    complete = {s: p for s, p in PAIRS.items() if all(done[r] >= BUDGET for r in p)}
    incomplete = [
        {"run": r, "iterations": done[r], "command": train_command(r)}
        for p in PAIRS.values()
        for r in p
        if done[r] < BUDGET
    ]
    if not complete:
        raise ValueError(
            f"no pair of teacher runs has {BUDGET} iterations; train (or resume) them with: "
            + "; ".join(x["command"] for x in incomplete)
        )
    rows = []
    curves: dict[str, dict[str, list[list[float]]]] = {g: {k: [] for k in CRITERIA} for g in GROUPS}
    for seed, pair in complete.items():
        for group, run_name in zip(GROUPS, pair, strict=True):
            row: dict = {"run": run_name, "group": group, "seed": seed}
            for key, thr in CRITERIA.items():
                c = _curve(run_name, key)
                hit = np.flatnonzero(c >= thr)
                row[f"iters_to_{key}"] = int(hit[0]) + 1 if hit.size else None
                row[f"final_{key}"] = float(c[-1])
                curves[group][key].append(c[::10].round(3).tolist())
            rows.append(row)
    return {
        "budget": BUDGET,
        "smooth": SMOOTH,
        "criteria": CRITERIA,
        "rows": rows,
        "incomplete": incomplete,  # left out until both runs of their pair reach the budget
        "summary": {g: _group_summary([r for r in rows if r["group"] == g]) for g in GROUPS},
        "curves_every_10": curves,
    }


def _group_summary(rows: list[dict]) -> dict[str, dict]:
    """Per criterion, over a group's runs: how many reach it, the iterations they need
    and the final smoothed values (mean, min, max)."""
    s = {}
    for key in CRITERIA:
        its = [r[f"iters_to_{key}"] for r in rows]
        got = [i for i in its if i is not None]
        fin = np.array([r[f"final_{key}"] for r in rows])
        s[key] = {
            "reached": len(got),
            "runs": len(its),
            "iters_mean": float(np.mean(got)) if got else None,
            "iters_min": min(got) if got else None,
            "iters_max": max(got) if got else None,
            "final_mean": float(fin.mean()),
            "final_min": float(fin.min()),
            "final_max": float(fin.max()),
        }
    return s


def _iters(x: dict) -> str:
    """A group's iterations to a criterion: mean (min-max) over the runs that reach it."""
    if not x.get("reached"):
        return "-"
    return f"{x['iters_mean']:.0f} ({x['iters_min']}-{x['iters_max']})"


def findings(res: dict) -> list[Finding]:
    s = res["summary"]
    w, n = s[GROUPS[0]], s[GROUPS[1]]
    seeds = ", ".join(str(x) for x in sorted({r["seed"] for r in res["rows"]}))
    pending = "".join(
        f"; {x['run']} not in yet ({x['iterations']}/{res['budget']} iterations)"
        for x in res.get("incomplete", [])
    )
    out = []
    for key in CRITERIA:
        a, b = w[key], n[key]
        fin = {g: [r[f"final_{key}"] for r in res["rows"] if r["group"] == g] for g in GROUPS}
        iv = combine([(1.0, fin[GROUPS[0]]), (-1.0, fin[GROUPS[1]])])
        its = (
            f"reached by {a['reached']}/{a['runs']} vs {b['reached']}/{b['runs']} runs, "
            f"after {_iters(a)} vs {_iters(b)} iterations (mean (min-max) of the runs "
            f"that reach it), seeds {seeds}{pending if key == next(iter(CRITERIA)) else ''}"
        )
        out.append(
            Finding(
                f"with o_w the teacher learns faster and ends higher: {LABELS[key]}",
                "",
                f"final {a['final_mean']:.2f} ({a['final_min']:.2f}-{a['final_max']:.2f}) vs "
                f"{b['final_mean']:.2f} ({b['final_min']:.2f}-{b['final_max']:.2f}); {its}",
                judge([iv], [a["final_mean"] > b["final_mean"]]),
                None,
                ci_text(iv, "", f"final {GROUPS[0]} - {GROUPS[1]}"),
            )
        )
    return out


def plot(res: dict, out: Path) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(1, len(CRITERIA), figsize=(4 * len(CRITERIA), 3.2))
    for ax, key in zip(axes, CRITERIA, strict=True):
        for group in GROUPS:
            c = np.array(res["curves_every_10"][group][key])
            it = np.arange(c.shape[1]) * 10 + 1
            line = ax.plot(it, c.mean(axis=0), label=group)[0]
            ax.fill_between(it, c.min(axis=0), c.max(axis=0), alpha=0.2, color=line.get_color())
        ax.axhline(CRITERIA[key], color="k", ls=":", lw=1)
        ax.set_xlabel("PPO iteration")
        ax.set_title(LABELS[key], fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    save(fig, out)
