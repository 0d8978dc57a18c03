"""Deployment soak (``lab.eval.soak``), the sim's fall count and the command statistics."""

from __future__ import annotations

import csv
import shutil

import numpy as np
import pytest

from lab.app.panels import falls_text
from lab.deploy.sim import AlmaSim
from lab.eval.command_stats import count_reversals, max_change
from lab.eval.soak import _Trace
from lab.learning.manifest import POLICIES_DIR


def test_count_reversals_uses_hysteresis():
    x = np.array([0.0, 0.1, 0.2, 0.04, -0.04, 0.03, -0.06, -0.2, 0.01, 0.06, 0.3, -0.1])
    # +0.1 .. then dips to -0.04 (inside the band: no reversal), -0.06 (one), 0.06 (two),
    # -0.1 (three)
    assert count_reversals(x[:, None]).tolist() == [3]
    both = np.stack([x, -x], axis=1)
    assert count_reversals(both).tolist() == [3, 3]
    assert count_reversals(np.zeros((10, 3))).tolist() == [0, 0, 0]


def test_max_change_over_a_window():
    t = np.arange(0.0, 2.0, 0.02)
    cmd = np.stack([0.5 * t, np.zeros_like(t), np.where(t > 1.0, 0.3, 0.0)], axis=1)
    lin, yaw = max_change(cmd, 0.02, 0.1)
    assert lin == pytest.approx(0.05)  # 0.5 m/s^2 over 0.1 s
    assert yaw == pytest.approx(0.3)  # the step


def test_command_figures_are_taken_between_resets():
    """A reset after a fall zeroes the command: that jump is not the controller's, so
    neither the largest change nor the reversals count it."""
    trace = _Trace(100, np.zeros(2))
    ramp = np.linspace(0.0, 0.4, 50)  # 0.4 m/s in 1 s: 0.04 m/s per 0.1 s
    trace.commands[:50, 0] = ramp
    trace.commands[50:, 0] = -ramp  # the reset's jump from +0.4 to 0, then a ramp down
    trace.resets.append(50)
    fig = trace.figures(minutes=2.0 / 60.0, policy_dt=0.02)
    assert fig["max_change_01s_lin"] == pytest.approx(5 * 0.4 / 49)
    assert fig["reversals_per_min"] == 0.0
    trace.resets.clear()  # one piece: the jump and the sign change count
    fig = trace.figures(minutes=2.0 / 60.0, policy_dt=0.02)
    assert fig["max_change_01s_lin"] > 0.4
    assert fig["reversals_per_min"] == pytest.approx(30.0)


def test_falls_are_counted_once_each_and_reset_clears_them():
    """A standing ALMA (joint PD, no policy) knocked over by a 900 N sideways push is one
    fall, logged with its time and as an event; it is not counted again while it lies
    there; Reset clears the count and the command (the respawned robot is at rest)."""
    sim = AlmaSim(arm="heavy", scene="flat")
    sim.step(100)
    assert sim.falls == [] and not sim.fallen and sim.tilt_deg < 5.0
    sim.start_push(np.array([0.0, 900.0, 0.0]), duration_s=0.5)
    sim.step(800)  # 4 s
    assert len(sim.falls) == 1 and sim.fallen
    assert 0.5 < sim.falls[0] < 4.5
    assert any(kind == "fall" for _, kind, _ in sim.stats.events)
    sim.step(200)
    assert len(sim.falls) == 1  # still down: the same fall
    text = falls_text(sim.falls, sim.time - sim.reset_time)
    assert "**1**" in text and f"{sim.falls[0]:.1f} s" in text
    sim.set_manual_command(np.array([0.3, 0.0, 0.2]))
    sim.step(40)
    assert np.linalg.norm(sim.command) > 0.1
    sim.reset()
    assert sim.falls == [] and not sim.fallen
    np.testing.assert_array_equal(sim.command, 0.0)  # the respawned robot starts at rest
    assert falls_text(sim.falls, 0.0).startswith("falls since reset: **0**")


@pytest.mark.slow
def test_soak_rows_go_to_the_runs_evals(tmp_path):
    """``log_soak`` appends a row of kind "soak" to the run's evals.csv, after upgrading
    the file's older rows (kind "criteria", their figures kept)."""
    from lab.eval.evals_csv import EVAL_FIELDS, log_soak
    from lab.eval.soak import run_soak
    from lab.learning.policy import load_policy

    run = tmp_path / "run"
    src = POLICIES_DIR / "runs" / "teacher_push_s0"
    run.mkdir()
    for f in ("latest.pt", "config.json", "progress.csv", "evals.csv"):
        shutil.copy(src / f, run / f)
    with open(run / "evals.csv", newline="") as f:
        before = list(csv.DictReader(f))
    policy = load_policy(run)
    res = run_soak(policy, arm="light", scene="flat", minutes=0.2, progress=False)
    assert res.holds >= 2 and np.isfinite(res.ee_error_median_m)
    assert res.commands.shape == (round(12.0 / 0.02), 3)
    out = log_soak(res, policy)
    assert out is not None and out == run / "evals.csv"
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == list(EVAL_FIELDS)
    assert len(rows) == len(before) + 1
    # older rows keep their kind; rows from before the kind column become "criteria"
    assert [r["kind"] for r in rows[:-1]] == [b.get("kind") or "criteria" for b in before]
    assert "criteria" in {r["kind"] for r in rows[:-1]}
    assert [r["rough_no_fall"] for r in rows[:-1]] == [r["rough_no_fall"] for r in before]
    last = rows[-1]
    assert last["kind"] == "soak" and last["soak_arm"] == "light"
    assert int(last["soak_falls"]) == res.falls and last["rough_no_fall"] == ""
    assert int(last["iteration"]) == policy.iteration
    assert last["soak_commit"] == res.commit  # read at the soak's start


def test_soak_rejects_bad_arguments():
    from lab.eval.soak import run_soak

    with pytest.raises(ValueError, match="unknown reference"):
        run_soak("teacher", reference="circle", progress=False)
    with pytest.raises(ValueError, match="minutes must be a positive"):
        run_soak("teacher", minutes=0.0, progress=False)
    with pytest.raises(ValueError, match="unknown arm configuration"):
        run_soak("teacher", arm="octopus", minutes=1.0, progress=False)


@pytest.mark.slow
def test_short_soak_on_flat_has_no_fall():
    """The shipped teacher walks 2 simulated minutes of Experiment 1 targets on flat ground
    with the heavy arm without a fall; its command reverses at most ~3 times per 5 s hold
    (all components) and changes by at most the MPC's rate bound per 0.1 s (0.113 m/s,
    0.15 rad/s). The EE error at the end of a hold: median below 5 cm (measured 16 mm
    over 24 holds)."""
    from lab.eval.soak import run_soak

    res = run_soak("teacher", arm="heavy", scene="flat", minutes=2.0, progress=False)
    assert res.falls == 0, res.fall_times_s
    assert res.reversals_per_min < 36.0
    assert res.max_change_01s_lin <= 0.8 * 0.1 * np.sqrt(2.0) + 0.01
    assert res.max_change_01s_yaw <= 1.5 * 0.1 + 0.01
    assert res.ee_error_median_m < 0.05


@pytest.mark.slow
def test_walking_plan_penalises_arm_accelerations_and_shakes_the_base_less():
    """The teacher walks 20 s of Experiment 1 targets (seed 0) on flat ground with the heavy
    arm: with the walking base's acceleration weight (``MpcWeights.alpha_walking``, 0.2)
    the yaw torque the arm exerts at its mount varies less than with the pinned base's
    2e-3 (std measured 7.6 against 11.7 Nm), and the lateral force too (19.1 against
    22.4 N)."""
    from lab.control.mpc import MpcConfig, MpcWeights
    from lab.eval import soak as S

    def mount_std(alpha_walking: float) -> np.ndarray:
        cfg = MpcConfig(
            weights=MpcWeights(alpha_walking=alpha_walking, alpha_station=alpha_walking)
        )
        sim = AlmaSim(arm="heavy", scene="flat", mpc_config=cfg)
        sim.set_policy("teacher")
        rng = np.random.default_rng(0)
        dt = sim.model.opt.timestep * sim.decimation
        steps, hold = round(20.0 / dt), round(5.0 / dt)
        w = np.zeros((steps, 6))
        for k in range(steps):
            if k % hold == 0:
                xy = rng.uniform(-S.SQUARE_HALF_M, S.SQUARE_HALF_M, 2)
                z = S._ground(sim, xy) + rng.uniform(*S.HEIGHT_RANGE_M)
                sim.set_target(np.array([*xy, z]))
            sim.step(sim.decimation)
            w[k] = sim.wrench_meas_b
        assert not sim.falls
        return w.std(axis=0)

    smooth, stiff = mount_std(MpcWeights().alpha_walking), mount_std(MpcWeights().alpha)
    assert smooth[5] < 0.8 * stiff[5]  # yaw torque
    assert smooth[1] < stiff[1]  # lateral force


def test_a_rough_only_rerun_is_logged_and_outranks_fewer_episodes(tmp_path):
    """``log_rough`` appends a row of kind "rough" (survival and episodes only), which the
    students table's ``rough_row`` prefers over a criteria row with fewer episodes, while
    ``criteria_row`` still returns the criteria row."""
    from lab.eval.evals_csv import log_rough
    from lab.eval.students import criteria_row, rough_row
    from lab.learning.policy import load_policy

    run = tmp_path / "run"
    src = POLICIES_DIR / "runs" / "teacher_push_s0"
    run.mkdir()
    for f in ("latest.pt", "config.json", "progress.csv", "evals.csv"):
        shutil.copy(src / f, run / f)
    policy = load_policy(run)
    crit = criteria_row(policy)
    assert crit is not None and int(crit["rough_episodes"]) < 1000
    out = log_rough({"no_fall_fraction": 0.123456, "episodes": 1000}, policy)
    assert out is not None and out == run / "evals.csv"
    with open(out, newline="") as f:
        last = list(csv.DictReader(f))[-1]
    assert last["kind"] == "rough" and last["rough_no_fall"] == "0.1235"
    assert last["rough_episodes"] == "1000" and last["ok_all"] == "" and last["diag"] == ""
    assert int(last["iteration"]) == policy.iteration
    best = rough_row(policy)
    assert best is not None and best["kind"] == "rough" and best["rough_episodes"] == "1000"
    again = criteria_row(policy)
    assert again is not None and {k: again[k] for k in crit} == crit


@pytest.mark.slow
def test_a_soak_with_pushes_pushes_once_per_hold_from_seeded_directions(monkeypatch):
    """``push_n``: an unannounced horizontal push of that size in the middle of every hold,
    its direction drawn from the soak's seed apart from the targets; the same seed gives
    the same pushes, and a push of more than 1000 N is refused."""
    from lab.eval.soak import PUSH_S, run_soak

    pushes: list[tuple[float, np.ndarray, float, float]] = []
    real = AlmaSim.start_push

    def spy(self, force_world, duration_s, announce_s=0.0, delay_s=0.0):
        pushes.append((self.time, np.asarray(force_world), duration_s, announce_s))
        real(self, force_world, duration_s, announce_s, delay_s)

    monkeypatch.setattr(AlmaSim, "start_push", spy)
    res = run_soak("ours", "heavy", "flat", 0.25, "exp1", seed=3, progress=False, push_n=60.0)
    first = list(pushes)
    assert [round(t, 2) for t, *_ in first] == [2.5, 7.5, 12.5]  # mid-hold, 5-s holds
    for _, f, dur, ann in first:
        assert abs(np.linalg.norm(f) - 60.0) < 1e-9 and f[2] == 0.0
        assert dur == PUSH_S and ann == 0.0
    pushes.clear()
    again = run_soak("ours", "heavy", "flat", 0.25, "exp1", seed=3, progress=False, push_n=60.0)
    assert all(np.array_equal(a[1], b[1]) for a, b in zip(first, pushes, strict=True))
    assert again.ee_error_median_m == res.ee_error_median_m
    with pytest.raises(ValueError, match=r"push_n must be in \[0, 1000\] N"):
        run_soak("ours", "heavy", "flat", 0.25, "exp1", push_n=2000.0)
