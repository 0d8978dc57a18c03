"""The evaluation tables of ``docs/evaluation.md``, generated from the runs' ``evals.csv``
(``lab.eval.evals_csv``) so that the page says what the measurements say::

    python -m lab.eval.tables            # rewrite the generated sections
    python -m lab.eval.tables --check    # fail when they are out of date

Each section sits between ``<!-- generated: NAME -->`` and ``<!-- /generated -->``:

- ``soaks``: every deployment soak (``lab.eval.soak``), the newest row per run, arm,
  scene, reference, length and seed, with the commit it ran from;
- ``exp1``: Experiment 1 (heavy arm, rough ground, 30 min) per run over its seeds with the
  newest loop code that has any (``lab.paths.loop_code``: soaks from different commits
  that ran the same loop count together; a row without one stands for its commit alone):
  falls, and the end-effector error at the end of a hold (median and 90th percentile,
  each seed's, and their mean and range);
- ``tracking``: the newest end-effector tracking row (``lab.eval.tracking``) per run.
"""

from __future__ import annotations

import csv
import json
import math
import re
import sys
from pathlib import Path

from lab.eval.evals_csv import EVAL_FIELDS
from lab.paths import REPO, RUNS_DIR

PAGE = REPO / "docs" / "evaluation.md"
_SECTION = re.compile(r"(<!-- generated: (\w+) -->\n)(.*?)(<!-- /generated -->)", re.S)


def _read(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _inherited(run: Path) -> set[tuple]:
    """The rows a branched run copied from the run it was branched from (``lab.train``'s
    ``--init-from`` copies its ancestors' evaluations): they measured the ancestors'
    checkpoints, not this run's."""
    try:
        source = json.loads((run / "config.json").read_text())["args"].get("init_from")
    except (OSError, ValueError, KeyError):
        return set()
    if not source or source == "None":
        return set()
    parent = Path(source)
    parent = parent if parent.is_absolute() else REPO / parent
    parent = parent if parent.is_dir() else parent.parent
    if not (parent / "evals.csv").is_file():
        return set()
    return {_same(r) for r in _read(parent / "evals.csv")}


def _same(r: dict[str, str]) -> tuple:
    """A row's measurement, the columns derived from git aside (``loop``)."""
    return tuple((k, r.get(k) or "") for k in EVAL_FIELDS if not k.endswith("_loop"))


def evals_rows(kind: str) -> list[dict[str, str]]:
    """Rows of ``kind`` from every run's ``evals.csv``, each with its ``run``, in file
    order; a branched run's rows copied from its source are left out (``_inherited``)."""
    out = []
    for f in sorted(RUNS_DIR.glob("*/evals.csv")):
        skip = _inherited(f.parent)
        out += [r | {"run": f.parent.name} for r in _read(f)
                if r.get("kind") == kind and _same(r) not in skip]  # fmt: skip
    return out


def _mm(v: str) -> str:
    try:
        return f"{1e3 * float(v):.0f}"
    except (TypeError, ValueError):
        return "-"


def _key(r: dict[str, str]) -> tuple:
    return (r["run"], r["soak_arm"], r["soak_scene"], r["soak_reference"], r["soak_minutes"],
            r.get("soak_seed") or "")  # fmt: skip


def soaks_table() -> str:
    newest: dict[tuple, dict[str, str]] = {}
    for r in evals_rows("soak"):
        newest[_key(r)] = r  # later rows replace earlier ones
    lines = [
        "| run | arm / scene / reference, min | seed | falls | EE median / p90 (mm) "
        "| tilt (deg) | reversals/min | commit |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for k in sorted(newest):
        r = newest[k]
        lines.append(
            f"| `{r['run']}` | {r['soak_arm']} / {r['soak_scene']} / {r['soak_reference']}, "
            f"{float(r['soak_minutes']):g} | {r.get('soak_seed') or '-'} | {r['soak_falls']} | "
            f"{_mm(r['soak_ee_err_median_m'])} / {_mm(r['soak_ee_err_p90_m'])} | "
            f"{r['soak_tilt_deg']} | {r['soak_reversals_per_min']} | {r['soak_commit']} |"
        )
    return "\n".join(lines)


def exp1_table() -> str:
    rows = [r for r in evals_rows("soak")
            if (r["soak_arm"], r["soak_scene"], r["soak_reference"]) == ("heavy", "rough", "exp1")
            and float(r["soak_minutes"] or 0) == 30.0 and r.get("soak_seed")]  # fmt: skip
    lines = ["| run | loop code (commits) | seeds | falls | EE median (mm): each, mean [min, max] "
             "| EE p90 (mm): each, mean [min, max] |", "|---|---|---|---|---|---|"]  # fmt: skip

    def code(r: dict[str, str]) -> str:
        return r.get("soak_loop") or r["soak_commit"]

    for run in sorted({r["run"] for r in rows}):
        mine = [r for r in rows if r["run"] == run]
        newest = code(mine[-1])  # the newest loop code with a seeded 30-min soak
        by_seed = {r["soak_seed"]: r for r in mine if code(r) == newest}
        seeds = sorted(by_seed, key=int)
        cells = []
        for col in ("soak_ee_err_median_m", "soak_ee_err_p90_m"):
            v = [1e3 * float(by_seed[s][col]) for s in seeds]
            each = " / ".join(f"{x:.0f}" for x in v)
            cells.append(f"{each}; {sum(v) / len(v):.0f} [{min(v):.0f}, {max(v):.0f}]")
        falls = " / ".join(by_seed[s]["soak_falls"] for s in seeds)
        commits = ", ".join(sorted({by_seed[s]["soak_commit"] for s in seeds}))
        where = newest if newest == commits else f"{newest} ({commits})"
        lines.append(
            f"| `{run}` | {where} | {', '.join(seeds)} | {falls} | {cells[0]} | {cells[1]} |"
        )
    return "\n".join(lines)


def _num(v: str, scale: float = 1.0, digits: int = 1) -> str:
    """A logged number scaled and rounded for a table ("inf" kept); "-" when not logged."""
    try:
        x = scale * float(v)
    except (TypeError, ValueError):
        return "-"
    return f"{x:.{digits}f}" if math.isfinite(x) else str(x)


def tracking_table() -> str:
    newest = {r["run"]: r for r in evals_rows("tracking")}
    lines = ["| run | settle to 1 cm, worst step (s) | final (cm) "
             "| moving 0.2 / 0.5 / 0.8 m/s mean (cm) | split: plan / base model / execution (cm) "
             "| idle drift (m/min, deg/min) | reach 1.5 m (s) | commit |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for run in sorted(newest):
        r = newest[run]
        moving = " / ".join(_num(r[f"track_moving_{v}_mean_m"], 100) for v in ("0.2", "0.5", "0.8"))
        split = " / ".join(
            _num(r[f"track_split_{k}_m"], 100, 2) for k in ("plan", "base", "execution")
        )
        lines.append(
            f"| `{run}` | {_num(r['track_settle_1cm_s'], digits=2)} | "
            f"{_num(r['track_final_m'], 100)} | {moving} | {split} | "
            f"{_num(r['track_idle_m_per_min'], digits=3)}, "
            f"{_num(r['track_idle_deg_per_min'], digits=2)} | "
            f"{_num(r['track_reach_s'], digits=2)} | {r['track_commit']} |"
        )
    return "\n".join(lines)


TABLES = {"soaks": soaks_table, "exp1": exp1_table, "tracking": tracking_table}


def render(text: str) -> str:
    """``text`` with every generated section rewritten."""

    def fill(m: re.Match) -> str:
        name = m.group(2)
        if name not in TABLES:
            raise ValueError(f"{PAGE}: unknown generated section {name!r}; known: {list(TABLES)}")
        return f"{m.group(1)}{TABLES[name]()}\n{m.group(4)}"

    return _SECTION.sub(fill, text)


def main() -> None:
    text = PAGE.read_text()
    new = render(text)
    if "--check" in sys.argv[1:]:
        if new != text:
            raise SystemExit(f"{PAGE} is out of date: run python -m lab.eval.tables")
        return
    Path(PAGE).write_text(new)
    print(f"wrote {PAGE}")


if __name__ == "__main__":
    main()
