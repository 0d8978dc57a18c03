"""Training curves of runs side by side (paper Fig. 8: teachers with / without o_w).

    python -m lab.eval.plot_training teacher_wrench_s0 teacher_nowrench_s0 --out curves.png

Reads ``policies/runs/<run>/progress.csv`` and plots the mean episode reward, the mean
episode length, the mean terrain level and the mean wrench-curriculum level (runs that
log it) against environment steps. Runs whose names
differ only by ``_s<seed>`` are drawn in one colour (one line per seed). ``--smooth N``
draws the running mean over the last N iterations (1: raw).
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path

import tyro

from lab.learning.manifest import POLICIES_DIR


def read_progress(run: str, root: Path = POLICIES_DIR) -> dict[str, list[float]]:
    path = root / "runs" / run / "progress.csv"
    if not path.is_file():
        raise ValueError(
            f"{path}: no progress.csv (runs: {sorted(p.name for p in (root / 'runs').glob('*'))})"
        )
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: [float(r[k]) for r in rows] for k in rows[0]} if rows else {}


def running_mean(values: list[float], window: int) -> list[float]:
    """Mean over the last ``window`` values at every index (fewer at the start); NaN
    entries (iterations before any episode ended) are skipped."""
    out, acc, n, buf = [], 0.0, 0, []
    for v in values:
        buf.append(v)
        if v == v:
            acc, n = acc + v, n + 1
        if len(buf) > window:
            old = buf.pop(0)
            if old == old:
                acc, n = acc - old, n - 1
        out.append(acc / n if n else float("nan"))
    return out


@dataclass
class PlotTrainingArgs:
    """Plot training curves."""

    runs: tyro.conf.Positional[list[str]]  # run names (directories under policies/runs/)
    out: str = "training_curves.png"
    smooth: int = 25  # running-mean window (iterations)


def main() -> None:
    a = tyro.cli(PlotTrainingArgs)
    if not a.runs:
        raise SystemExit("give at least one run name (a directory under policies/runs/)")
    if a.smooth < 1:
        raise SystemExit(f"--smooth must be >= 1 iteration; got {a.smooth}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 4, figsize=(18, 4))
    colours: dict[str, str] = {}
    palette = ["tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple"]
    for run in a.runs:
        d = read_progress(run)
        if not d:
            continue
        group = re.sub(r"_s\d+$", "", run)
        c = colours.setdefault(group, palette[len(colours) % len(palette)])
        steps = [s / 1e6 for s in d["env_steps"]]
        for k, key in enumerate(("mean_reward", "mean_episode_len_s", "level", "wrench_level")):
            if key in d:
                ax[k].plot(steps, running_mean(d[key], a.smooth), color=c, alpha=0.8, label=run)
    titles = ("mean episode reward", "mean episode length (s)", "mean terrain level (row)",
              "mean wrench level (max episode scale)")  # fmt: skip
    for k, title in enumerate(titles):
        ax[k].set_title(title)
        ax[k].set_xlabel("env steps (millions)")
        ax[k].grid(alpha=0.3)
    ax[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(a.out, dpi=90)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
