"""A training run's ``progress.csv`` (one row per iteration, written by ``lab.train``)."""

from __future__ import annotations

import csv
from pathlib import Path


def cumulative_wall_s(rows: list[dict]) -> list[float]:
    """Training wall-clock per ``progress.csv`` row, summed over resumed segments (each
    process restarts its clock; a resumed segment's first rows continue the last one)."""
    out, offset, prev = [], 0.0, 0.0
    for r in rows:
        w = float(r["wall_s"])
        if w < prev:
            offset += prev
        prev = w
        out.append(offset + w)
    return out


def wall_s_at(progress: Path, iteration: int) -> float | None:
    """Training wall-clock (s, ``cumulative_wall_s``) at ``iteration`` of a run's
    ``progress.csv``; None when the file or a row up to ``iteration`` is missing."""
    if not progress.is_file():
        return None
    with open(progress, newline="") as f:
        rows = list(csv.DictReader(f))
    walls = cumulative_wall_s(rows)
    done = [w for r, w in zip(rows, walls, strict=True) if int(r["iteration"]) <= iteration]
    return done[-1] if done else None
