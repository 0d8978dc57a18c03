"""A paper claim set against our figure: the rows of ``results/REPORT.md``.

``verdict`` is computed from the numbers (``lab.experiments.stats``): from the 95 %
interval over seeds of the difference the claim is about, one of *reproduced*, *same
direction, not significant*, *opposite direction* or *opposite, significant*; ``ci``
gives that difference and its interval in words. With a paper figure, ``ratio`` is ours /
the paper's.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from lab.experiments.stats import Interval, combine, direction_only, worst


@dataclass
class Finding:
    claim: str  # the paper's claim or figure, in words
    paper: str  # the paper's figure ("" when it gives only a plot or a direction)
    ours: str  # our figure, in words with units
    verdict: str  # one of ``lab.experiments.stats.VERDICTS``
    ratio: float | None = None  # ours / paper, where the paper gives a number
    ci: str = ""  # the compared difference(s) with the 95 % interval, in words


def seed_values(entry: dict) -> list[float] | None:
    """The per-seed values of a ``common.spread`` entry (None in a result saved before
    they were kept: only its mean, min and max)."""
    v = entry.get("values")
    return None if v is None else [float(x) for x in v]


def exceeds(high: dict, low: dict) -> Interval | None:
    """``mean(high) - mean(low)`` of two ``common.spread`` entries with Welch's interval;
    None without per-seed values."""
    a, b = seed_values(high), seed_values(low)
    if a is None or b is None:
        return None
    return combine([(1.0, a), (-1.0, b)])


def ci_text(iv: Interval | None, unit: str = "", label: str = "") -> str:
    """``label +d [lo, hi] unit``; "" without an interval."""
    if iv is None:
        return ""
    head = f"{label} " if label else ""
    return f"{head}{iv.value:+.3g} [{iv.lo:.3g}, {iv.hi:.3g}]{' ' + unit if unit else ''}"


def cis_text(labels: Sequence[str], intervals: Sequence[Interval | None], unit: str) -> str:
    """``ci_text`` of each labelled interval, joined; those missing left out."""
    return "; ".join(
        ci_text(iv, unit, lab) for lab, iv in zip(labels, intervals, strict=True) if iv
    )


def judge(intervals: Sequence[Interval | None], holds: Sequence[bool]) -> str:
    """The claim's verdict from its comparisons' intervals (each ``D > 0`` in the paper's
    direction), the worst of them; from ``holds`` (their directions) alone when any
    interval is missing."""
    if intervals and all(iv is not None for iv in intervals):
        return worst(iv.verdict for iv in intervals if iv is not None)
    return worst(direction_only(h) for h in holds) if holds else direction_only(False)


def below(
    summary: dict, low: list[str], high: str, key: str, label: str, unit: str, claim: str
) -> Finding | None:
    """The claim that each of ``low`` has a smaller mean ``key`` than ``high``; None when
    ``high`` or every one of ``low`` was not run (a run narrowed by ``--policies``)."""
    s = summary[key]
    present = [v for v in low if v in s]
    if high not in s or not present:
        return None
    ivs = [exceeds(s[high], s[v]) for v in present]
    holds = [s[v]["mean"] < s[high]["mean"] for v in present]
    ours = "; ".join(f"{v} {s[v]['mean']:.3g}" for v in present)
    ours += f"; {high} {s[high]['mean']:.3g} {unit} ({label})"
    ci = cis_text([f"{high} - {v}" for v in present], ivs, unit)
    return Finding(claim, "", ours, judge(ivs, holds), None, ci)


def kept(found: Iterable[Finding | None]) -> list[Finding]:
    """The findings that could be judged (``below`` gives None for the others)."""
    return [f for f in found if f is not None]
