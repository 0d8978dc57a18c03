"""A training run's ``progress.csv`` (one row per iteration, written by ``lab.train``)."""

from __future__ import annotations

import csv
import os
from pathlib import Path

from lab.arrays import to_numpy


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


def trim_progress(path: Path, last_iteration: int) -> None:
    """Keep the complete rows of ``progress.csv`` up to ``last_iteration`` (what the
    checkpoint holds): after a hard kill the file can hold later or half-written rows."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return
    header, keep = rows[0], [rows[0]]
    for r in rows[1:]:
        if len(r) == len(header) and all(r) and int(r[0]) <= last_iteration:
            keep.append(r)
    if len(keep) != len(rows):
        tmp = path.with_suffix(".tmp")
        with open(tmp, "w", newline="") as f:
            csv.writer(f).writerows(keep)
        os.replace(tmp, path)


class ProgressWriter:
    """``progress.csv``: one row per iteration (trimmed back to the checkpoint on resume),
    and the wall-clock of the run before this process (``wall0``, which the rows continue)."""

    HEADER = (
        "iteration", "env_steps", "wall_s", "mean_reward", "mean_episode_len_s", "level",
        "wrench_level", "fps",
    )  # fmt: skip

    def __init__(self, path: Path, start_it: int) -> None:
        if start_it > 0 and path.exists():
            trim_progress(path, start_it)  # rows past the checkpoint (a hard kill) go
        new_file = not path.exists() or start_it == 0
        self.wall0 = 0.0
        if start_it > 0 and not new_file:
            with open(path, newline="") as f:
                last = list(csv.DictReader(f))
            self.wall0 = float(last[-1]["wall_s"]) if last else 0.0
        self._file = open(path, "w" if start_it == 0 else "a", newline="")
        self._writer = csv.writer(self._file)
        if new_file:
            self._writer.writerow(self.HEADER)

    def row(self, it: int, env_steps: int, wall_s: float, runner, env, fps: float, bar) -> None:
        lb = runner.logger
        rew = float(sum(lb.rewbuffer) / len(lb.rewbuffer)) if lb.rewbuffer else float("nan")
        ep_len = float(sum(lb.lenbuffer) / len(lb.lenbuffer)) * env.dt if lb.lenbuffer else 0.0
        lvl, wl = float(to_numpy(env.level).mean()), float(env.wrench_level.mean())
        self._writer.writerow(
            [it, env_steps, round(wall_s, 2), round(rew, 4), round(ep_len, 3),
             round(lvl, 3), round(wl, 3), round(fps)]
        )  # fmt: skip
        bar.set_postfix(rew=f"{rew:.2f}", ep_s=f"{ep_len:.1f}", lvl=f"{lvl:.2f}",
                        wl=f"{wl:.2f}", fps=f"{fps:.0f}")  # fmt: skip
        bar.update(1)

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()
