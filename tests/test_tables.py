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


def test_the_tracking_table_rounds_each_figure_and_keeps_inf(tmp_path, monkeypatch):
    """Logged floats (``1.4000000000000001``) are shown rounded, in cm where the column says
    so; a step that never settled shows ``inf``, a reference not run ``-``."""
    monkeypatch.setattr(tables, "RUNS_DIR", tmp_path)
    row = {"iteration": 600, "kind": "tracking", "track_settle_1cm_s": 1.4000000000000001,
           "track_final_m": 0.0031, "track_moving_0.2_mean_m": 0.0061,
           "track_moving_0.5_mean_m": 0.0149, "track_moving_0.8_mean_m": 0.033,
           "track_split_plan_m": 0.0045, "track_split_base_m": 0.0088,
           "track_split_execution_m": 0.0219, "track_idle_m_per_min": 0.002,
           "track_idle_deg_per_min": 0.18, "track_reach_s": "", "track_commit": "abc"}  # fmt: skip
    _run(tmp_path, "student_x_s0", [row, row | {"iteration": 601, "track_settle_1cm_s": "inf"}])
    lines = tables.tracking_table().splitlines()
    assert len(lines) == 3  # the newest row only
    assert lines[2] == ("| `student_x_s0` | inf | 0.3 | 0.6 / 1.5 / 3.3 | 0.45 / 0.88 / 2.19 "
                        "| 0.002, 0.18 | - | abc |"), lines[2]  # fmt: skip
    _run(tmp_path, "student_y_s0", [row])
    assert "| `student_y_s0` | 1.40 | 0.3 |" in tables.tracking_table()
