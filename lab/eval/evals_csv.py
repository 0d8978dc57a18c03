"""A training run's ``evals.csv``: its columns, and the rows the evaluations append.

Every row starts with the checkpoint's iteration, its env steps and the cumulative training
wall-clock at that iteration (from the run's ``progress.csv``), then fills the columns of
its ``kind``: "criteria" (``lab.eval.teacher.evaluate``), "rough" (survival alone),
"soak" (``lab.eval.soak``) or "tracking" (``lab.eval.tracking``); the others stay empty.
An older file is rewritten to the current columns before a row is appended.
"""

from __future__ import annotations

import csv
import functools
from pathlib import Path

from lab.learning.policy import LoadedPolicy
from lab.learning.progress import cumulative_wall_s
from lab.paths import RUNS_DIR, loop_code

EVAL_FIELDS = (
    *("iteration", "env_steps", "train_wall_s", "rough_no_fall", "track_err_max"),
    *("flat_falls", "diag", "lateral", "push_announced_N", "push_reactive_N", "push_hidden_N"),
    *("ok_rough", "ok_tracking", "ok_trot", "ok_push", "ok_all"),
    # the same push limits measured from the push onset (see the module docstring)
    *("push_announced_onset_N", "push_reactive_onset_N", "push_hidden_onset_N"),
    "rough_episodes",
    # changing commands (the MPC's stream; ``changing_commands``)
    *("changing_no_fall", "changing_track_err", "changing_track_err_held"),
    # deployment soaks (``lab.eval.soak``): rows of kind "soak" fill only these
    *("kind", "soak_arm", "soak_scene", "soak_reference", "soak_minutes", "soak_falls"),
    *("soak_falls_per_hour", "soak_ee_err_median_m", "soak_ee_err_p90_m", "soak_tilt_deg"),
    *("soak_reversals_per_min", "soak_max_change_lin", "soak_max_change_yaw", "soak_commit"),
    "soak_wrench_input",  # what filled the wrench observation: "prediction" or "decoded"
    # end-effector tracking (``lab.eval.tracking``): rows of kind "tracking" fill only these
    *("track_settle_1cm_s", "track_settle_3cm_s", "track_final_m"),
    *(f"track_moving_{v}_{m}_m" for v in ("0.2", "0.5", "0.8") for m in ("mean", "p95")),
    *("track_idle_m_per_min", "track_idle_deg_per_min", "track_idle_ee_m", "track_reach_s"),
    *("track_exp1_median_m", "track_exp1_p90_m", "track_falls", "track_commit"),
    *(f"track_split_{k}_m" for k in ("total", "preview", "plan", "base", "execution")),
    "soak_seed",  # the soak reference's seed (rows before it: empty)
    # ``lab.paths.loop_code`` of the row's commit: the same for every commit that ran the
    # same loop (empty for a commit with uncommitted changes, whose code git does not hold)
    "soak_loop",
    "track_loop",
)
_PUSH_COLS = ("push_announced_N", "push_reactive_N", "push_hidden_N")


def _upgrade_evals(path: Path) -> None:
    """Rewrite an ``evals.csv`` from before the newer columns existed (missing ones stay
    empty). Rows from before the onset columns measured their push figures from the
    onset, so those move there and the announcement-referenced columns stay empty. Rows
    from before the loop columns get their commit's loop hash (``loop_of``)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows or set(EVAL_FIELDS) <= set(rows[0]):
        return
    for r in rows:
        if "push_announced_onset_N" not in r:
            for col in _PUSH_COLS:
                r[col.replace("_N", "_onset_N")] = r.get(col, "")
                r[col] = ""
        if "soak_loop" not in r:
            r["soak_loop"] = loop_of(r.get("soak_commit") or "")
            r["track_loop"] = loop_of(r.get("track_commit") or "")
        for col in EVAL_FIELDS:
            r.setdefault(col, "")
        r["kind"] = r["kind"] or "criteria"
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(EVAL_FIELDS), extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    tmp.replace(path)


def _run_row(policy: LoadedPolicy) -> tuple[Path, dict] | None:
    """The run directory of ``policy`` (``run_dir_of``) and the start of its evaluation
    row: iteration, env steps and cumulative training wall-clock at that iteration. None
    when the policy has no run or the run's progress has no row for its iteration."""
    found = run_dir_of(policy)
    if found is None:
        return None
    run, it = found
    progress = run / "progress.csv"
    with open(progress, newline="") as f:
        rows = list(csv.DictReader(f))
    walls = cumulative_wall_s(rows)
    match = [k for k, r in enumerate(rows) if int(r["iteration"]) == it]
    if not match:
        print(f"{progress}: no row for iteration {it}; evaluation not logged")
        return None
    k = match[-1]
    row = {"iteration": it, "env_steps": rows[k]["env_steps"], "train_wall_s": round(walls[k], 1)}
    return run, row


def log_rough(rough: dict, policy: LoadedPolicy) -> Path | None:
    """Append a rough-terrain survival figure (``rough_survival``) alone to the policy's
    run's ``evals.csv`` as a row of kind "rough"; None when it has no run."""
    found = _run_row(policy)
    if found is None:
        return None
    run, row = found
    row["rough_no_fall"] = round(rough["no_fall_fraction"], 4)
    row["rough_episodes"] = rough["episodes"]
    row["kind"] = "rough"
    return _append_row(run / "evals.csv", row)


def log_evaluation(report: dict, policy: LoadedPolicy) -> Path | None:
    """Append ``report`` to the ``evals.csv`` of the run the policy comes from
    (``run_dir_of``); None when it has none."""
    found = _run_row(policy)
    if found is None:
        return None
    run, row = found
    flat, push, ok = report["flat"], report["push"], report["criteria"]
    row |= {
        "rough_no_fall": round(report["rough"]["no_fall_fraction"], 4),
        "track_err_max": max(flat["mean_error_per_speed"]),
        "flat_falls": flat["falls"],
        "diag": round(flat["diagonal_contact_agreement"], 3),
        "lateral": round(flat["lateral_contact_agreement"], 3),
        "rough_episodes": report["rough"].get("episodes", ""),
        "kind": "criteria",
    }
    for m in ("announced", "reactive", "hidden"):
        row[f"push_{m}_N"] = push[m]["max_force_withstood_N"]
        row[f"push_{m}_onset_N"] = push[m].get("max_force_withstood_from_onset_N", "")
    for c in ("rough", "tracking", "trot", "push", "all"):
        row[f"ok_{c}"] = int(ok[c])
    ch = report.get("changing")
    if ch:
        row["changing_no_fall"] = round(ch["no_fall_fraction"], 4)
        row["changing_track_err"] = round(ch["mean_tracking_error"], 4)
        row["changing_track_err_held"] = round(ch["mean_tracking_error_held"], 4)
    return _append_row(run / "evals.csv", row)


def _append_row(out: Path, row: dict) -> Path:
    """Append ``row`` (EVAL_FIELDS keys; missing ones empty) to ``out``, upgrading an
    older file's columns first."""
    new = not out.is_file()
    if not new:
        _upgrade_evals(out)
    with open(out, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(EVAL_FIELDS), restval="")
        if new:
            w.writeheader()
        w.writerow(row)
    return out


def run_dir_of(policy: LoadedPolicy) -> tuple[Path, int] | None:
    """The training run directory a policy comes from and its iteration: the directory of
    a training checkpoint, or the run a shipped policy records (``config.json``'s
    ``shipped.run``). None when neither is there."""
    if (policy.path.parent / "progress.csv").is_file() and policy.iteration is not None:
        return policy.path.parent, policy.iteration
    shipped = policy.config.get("shipped") or {}
    run, it = shipped.get("run"), shipped.get("iteration")
    if not run or it is None:
        return None
    d = RUNS_DIR / str(run)
    return (d, int(it) + 1) if (d / "progress.csv").is_file() else None


def log_soak(res, policy: LoadedPolicy) -> Path | None:
    """Append a soak's figures (``lab.eval.soak.SoakResult``) to its run's ``evals.csv``
    as a row of kind "soak"; None when the policy has no training run."""
    found = run_dir_of(policy)
    if found is None:
        return None
    run, it = found
    with open(run / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    walls = cumulative_wall_s(rows)
    match = [k for k, r in enumerate(rows) if int(r["iteration"]) == it]
    k = match[-1] if match else len(rows) - 1
    row = {
        "iteration": it,
        "env_steps": rows[k]["env_steps"] if rows else "",
        "train_wall_s": round(walls[k], 1) if rows else "",
        "kind": "soak",
        "soak_arm": res.arm,
        "soak_scene": res.scene,
        "soak_reference": res.reference,
        "soak_minutes": res.minutes,
        "soak_falls": res.falls,
        "soak_falls_per_hour": round(res.falls_per_hour, 2),
        "soak_ee_err_median_m": round(res.ee_error_median_m, 4),
        "soak_ee_err_p90_m": round(res.ee_error_p90_m, 4),
        "soak_tilt_deg": round(res.mean_tilt_deg, 2),
        "soak_reversals_per_min": round(res.reversals_per_min, 2),
        "soak_max_change_lin": round(res.max_change_01s_lin, 3),
        "soak_max_change_yaw": round(res.max_change_01s_yaw, 3),
        "soak_commit": res.commit,
        "soak_wrench_input": policy.wrench_input,
        "soak_seed": res.seed,
        "soak_loop": loop_of(res.commit),
    }
    return _append_row(run / "evals.csv", row)


def log_tracking(figures: dict, policy: LoadedPolicy) -> Path | None:
    """Append a tracking evaluation's columns (``lab.eval.tracking.summary_row``) to the
    policy's run's ``evals.csv`` as a row of kind "tracking"; None without a run."""
    found = _run_row(policy)
    if found is None:
        return None
    run, row = found
    loop = {"track_loop": loop_of(figures.get("track_commit", ""))}
    return _append_row(run / "evals.csv", row | figures | loop | {"kind": "tracking"})


@functools.cache
def loop_of(commit: str) -> str:
    """``lab.paths.loop_code`` of a row's commit, from git; empty for a commit with
    ``-dirty`` (its code was not committed) or one git does not know."""
    if not commit or commit.endswith("-dirty") or commit == "unknown":
        return ""
    code = loop_code(commit)
    return "" if code == "unknown" else code
