"""The experiments' plots: matplotlib without a display, saved beside ``result.json``,
and bars at the seeds' mean with whiskers to their min and max (``common.spread``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig: Any, out: Path) -> None:
    """Lay out ``fig``, write it to ``out`` and close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def whiskers(stats: Sequence[Mapping[str, float]]) -> list[list[float]]:
    """``yerr`` of bars at the means of ``spread`` entries: down to the min, up to the max."""
    return [[s["mean"] - s["min"] for s in stats], [s["max"] - s["mean"] for s in stats]]


def grouped_bars(
    ax: Any, groups: Mapping[str, Mapping[str, Mapping[str, float]]], variants: Sequence[str]
) -> None:
    """A bar per variant (``spread`` entries ``groups[group][variant]``) side by side in
    each group, the groups at x = 0, 1, ...; a variant missing from a group has no bar
    there."""
    width = 0.8 / len(variants)
    for j, v in enumerate(variants):
        xs, stats = [], []
        for i, g in enumerate(groups.values()):
            if v in g:
                xs.append(i + (j - (len(variants) - 1) / 2) * width)
                stats.append(g[v])
        mean = [s["mean"] for s in stats]
        ax.bar(xs, mean, width * 0.9, yerr=whiskers(stats), capsize=3, label=v)
