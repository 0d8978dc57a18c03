"""A paper claim set against our figure: the rows of ``results/REPORT.md``.

``verdict`` is computed from the numbers: a claim of a direction ("A below B") is
``reproduced`` when every compared mean goes the paper's way, ``partly`` when some do,
``not`` when none do; with a paper figure, ``ratio`` is ours / the paper's. ``overlap`` says
that the seeds' ranges of the compared policies overlap: the difference is inside the
seed-to-seed spread.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass


@dataclass
class Finding:
    claim: str  # the paper's claim or figure, in words
    paper: str  # the paper's figure ("" when it gives only a plot or a direction)
    ours: str  # our figure, in words with units
    verdict: str  # "reproduced", "partly" or "not"
    ratio: float | None = None  # ours / paper, where the paper gives a number
    overlap: bool = False  # the compared seed ranges overlap


def verdict_of(holds: list[bool]) -> str:
    """The verdict (module docstring) of a claim whose comparisons came out ``holds``."""
    if holds and all(holds):
        return "reproduced"
    return "partly" if any(holds) else "not"


def ranges_overlap(a: dict, b: dict) -> bool:
    """Whether the [min, max] ranges of two ``common.spread`` entries overlap."""
    return a["min"] <= b["max"] and b["min"] <= a["max"]


def below(
    summary: dict, low: list[str], high: str, key: str, label: str, unit: str, claim: str
) -> Finding | None:
    """The claim that each of ``low`` has a smaller mean ``key`` than ``high``; None when
    ``high`` or every one of ``low`` was not run (a run narrowed by ``--policies``)."""
    s = summary[key]
    present = [v for v in low if v in s]
    if high not in s or not present:
        return None
    holds = [s[v]["mean"] < s[high]["mean"] for v in present]
    ours = "; ".join(f"{v} {s[v]['mean']:.3g}" for v in present)
    ours += f"; {high} {s[high]['mean']:.3g} {unit} ({label})"
    overlap = any(ranges_overlap(s[v], s[high]) for v in present)
    return Finding(claim, "", ours, verdict_of(holds), None, overlap)


def kept(found: Iterable[Finding | None]) -> list[Finding]:
    """The findings that could be judged (``below`` gives None for the others)."""
    return [f for f in found if f is not None]
