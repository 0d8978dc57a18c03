"""The generated evaluation tables (``lab.eval.tables``): which rows stand for which run."""

from __future__ import annotations

import csv
import json

from lab.eval import tables
from lab.eval.evals_csv import EVAL_FIELDS


def _soak(seed: int, commit: str, loop: str, p90: float, iteration: int = 600) -> dict:
    return {"iteration": iteration, "kind": "soak", "soak_arm": "heavy", "soak_scene": "rough",
            "soak_reference": "exp1", "soak_minutes": 30.0, "soak_falls": 0,
            "soak_ee_err_median_m": 0.013, "soak_ee_err_p90_m": p90, "soak_commit": commit,
            "soak_seed": seed, "soak_loop": loop}  # fmt: skip


def _run(root, name: str, rows: list[dict], init_from: str | None = None) -> None:
    d = root / name
    d.mkdir(parents=True)
    (d / "config.json").write_text(json.dumps({"args": {"init_from": str(init_from)}}))
    with open(d / "evals.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(EVAL_FIELDS))
        w.writeheader()
        w.writerows({k: r.get(k, "") for k in EVAL_FIELDS} for r in rows)


def test_exp1_counts_seeds_of_one_loop_code_across_commits(tmp_path, monkeypatch):
    """Seeds run from two commits with the same loop code form one row; an older loop
    code's seeds and a dirty commit's seed (no loop code) do not join it."""
    monkeypatch.setattr(tables, "RUNS_DIR", tmp_path)
    _run(tmp_path, "student_x_s0", [
        _soak(0, "aaaa", "old", 0.090), _soak(1, "bbbb-dirty", "", 0.080),
        _soak(2, "cccc", "new", 0.040), _soak(3, "dddd", "new", 0.050),
    ])  # fmt: skip
    row = tables.exp1_table().splitlines()[2]
    assert row.startswith("| `student_x_s0` | new (cccc, dddd) | 2, 3 | 0 / 0 |"), row
    assert "40 / 50; 45 [40, 50]" in row, row


def test_a_branched_run_does_not_list_the_rows_it_copied(tmp_path, monkeypatch):
    """A run branched from another copies its evaluations (``--init-from``); the tables
    list those under the source only, and the branched run's own rows under it."""
    monkeypatch.setattr(tables, "RUNS_DIR", tmp_path)
    parent = [_soak(0, "aaaa", "L", 0.070, iteration=4700)]
    _run(tmp_path, "teacher_a_s0", parent)
    _run(tmp_path, "teacher_b_s0", [*parent, _soak(0, "eeee", "L", 0.030, iteration=5000)],
         init_from=str(tmp_path / "teacher_a_s0"))  # fmt: skip
    got = [(r["run"], r["iteration"]) for r in tables.evals_rows("soak")]
    assert got == [("teacher_a_s0", "4700"), ("teacher_b_s0", "5000")], got
