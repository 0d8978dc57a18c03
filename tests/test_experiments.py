"""The experiments: the report comes from the result files, the shared occlusion code path,
a reduced push comparison, and ``all --quick`` end to end."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from lab.experiments import EXPERIMENTS, stats
from lab.experiments.findings import below
from lab.experiments.report import write_report


def _disturbance_result(reduction: float) -> dict:
    return {
        "experiment": "ee_disturbance", "command": "python -m lab.experiments ee_disturbance",
        "commit": "0123456789abcdef", "quick": True, "seeds": [], "policies": {},
        "wall_s": 12.0,
        "results": {"force_N": 60.0, "seconds": 6.0, "base_rms_x_m": 0.1,
                    "ee_rms_x_m": 0.1 * (1 - reduction), "reduction": reduction,
                    "falls": 0, "base_x": [0.0], "ee_x": [0.0], "trace_dt_s": 0.1,
                    "paper_reduction": 0.57},
    }  # fmt: skip


def test_the_report_is_regenerated_from_the_result_files(tmp_path):
    d = tmp_path / "ee_disturbance"
    d.mkdir()
    (d / "result.json").write_text(json.dumps(_disturbance_result(0.67)))
    first = write_report(tmp_path).read_text()
    assert "67 %" in first and "| 1.18 |" in first
    assert "| same direction, not significant |" in first  # one run: a direction, no interval
    assert "1 claims: 0 reproduced; 1 same direction, not significant; 0 opposite" in first
    assert "Not run yet: " in first and "ee_random" in first
    doc = json.loads((d / "result.json").read_text())
    doc["results"]["reduction"], doc["results"]["ee_rms_x_m"] = -0.20, 0.12
    (d / "result.json").write_text(json.dumps(doc))
    second = write_report(tmp_path).read_text()
    assert second != first
    assert "-20 %" in second and "| -0.35 |" in second and "| opposite direction |" in second
    (d / "notes.md").write_text("The base was pushed by hand on hardware.")
    assert "pushed by hand" in write_report(tmp_path).read_text()


def _s(*values: float) -> dict:
    from lab.experiments.common import spread

    return spread(values)


def test_welch_intervals_match_scipy_and_the_t_table():
    """A two-sample interval is Welch's (as scipy's ``ttest_ind(equal_var=False)``); a
    one-sample one over 5 seeds uses t(0.975, 4) = 2.776; one seed gives no bound."""
    from scipy.stats import ttest_ind

    a, b = [3.1, 2.7, 3.6, 3.3, 2.9], [2.0, 2.6, 1.7, 2.2, 2.4]
    iv = stats.combine([(1.0, a), (-1.0, b)])
    ref = ttest_ind(a, b, equal_var=False).confidence_interval(0.95)
    assert abs(iv.lo - ref.low) < 1e-9 and abs(iv.hi - ref.high) < 1e-9
    x = np.array([150.0, 170.0, 160.0, 140.0, 180.0])
    one = stats.combine([(1.0, x)], const=-120.0)
    half = 2.7764451 * x.std(ddof=1) / np.sqrt(5)
    assert abs(one.value - 40.0) < 1e-12 and abs(one.lo - (40.0 - half)) < 1e-5
    assert stats.combine([(1.0, [1.0]), (-1.0, b)]).lo == -np.inf


def test_a_verdict_is_one_of_four_and_a_claim_takes_its_worst_comparison():
    iv = stats.Interval
    assert iv(1.0, 0.2, 1.8).verdict == stats.REPRODUCED
    assert iv(1.0, -0.2, 2.2).verdict == stats.SAME
    assert iv(-1.0, -2.2, 0.2).verdict == stats.OPPOSITE
    assert iv(0.0, -1.0, 1.0).verdict == stats.OPPOSITE  # no difference is not the paper's
    assert iv(-1.0, -1.8, -0.2).verdict == stats.OPPOSITE_SIGNIFICANT
    assert stats.worst([stats.REPRODUCED, stats.SAME]) == stats.SAME
    with pytest.raises(ValueError, match="no verdicts"):
        stats.worst([])


def test_a_claim_of_direction_is_judged_by_the_interval_of_its_differences():
    summary = {"tilt": {"ours": _s(2.0, 1.9, 2.1, 2.05, 1.95), "inst": _s(3.5, 3.2, 3.8, 3.6, 3.4),
                        "none": _s(3.0, 1.5, 4.5, 2.0, 4.0)}}  # fmt: skip
    f = below(summary, ["ours"], "inst", "tilt", "tilt", "deg", "claim")
    assert f is not None and f.verdict == stats.REPRODUCED and "inst - ours +1.5 [" in f.ci
    f = below(summary, ["ours", "inst"], "none", "tilt", "tilt", "deg", "claim")
    assert f is not None and f.verdict == stats.OPPOSITE  # inst above none, inside the noise
    f = below(summary, ["ours"], "none", "tilt", "tilt", "deg", "claim")
    assert f is not None and f.verdict == stats.SAME  # ours below, but none spreads 1.5-4.5
    summary["tilt"]["far"] = _s(5.0, 5.1, 4.9, 5.05, 4.95)
    f = below(summary, ["far"], "inst", "tilt", "tilt", "deg", "claim")
    assert f is not None and f.verdict == stats.OPPOSITE_SIGNIFICANT
    # a result saved before the per-seed values were kept: its direction alone
    old = {"tilt": {k: {x: v[x] for x in ("mean", "min", "max", "n")}
                    for k, v in summary["tilt"].items()}}  # fmt: skip
    f = below(old, ["ours"], "inst", "tilt", "tilt", "deg", "claim")
    assert f is not None and f.verdict == stats.SAME and f.ci == ""
    # a run narrowed by --policies cannot judge a claim about a policy it did not run
    assert below(summary, ["ours"], "absent", "tilt", "tilt", "deg", "claim") is None
    assert below(summary, ["absent"], "none", "tilt", "tilt", "deg", "claim") is None
    from lab.experiments.tracking import ee_random_findings

    metrics = ("mean_tilt_deg", "mean_rollpitch_rate", "mean_vel_error")
    ours_only = {"summary": {k: {"ours": _s(1.0, 1.1)} for k in metrics}}
    assert ee_random_findings(ours_only) == []
    both = {"summary": {k: {"ours": _s(1.0, 1.1, 0.9), "no_wrench": _s(2.0, 2.1, 1.9)}
                        for k in metrics}}  # fmt: skip
    assert [f.verdict for f in ee_random_findings(both)] == [stats.REPRODUCED] * 3


def test_the_occlusion_findings_judge_drops_by_their_intervals():
    from lab.experiments.occlusion import findings

    clear = {"0.0": _s(8, 10, 9), "0.2": _s(6, 7, 6.5), "0.4": _s(1, 2, 1.5),
             "0.6": _s(1.5, 2.5, 2), "0.8": _s(3, 4, 3.5)}  # fmt: skip
    checks = {"0.0_and_0.2_cost_most": True, "0.8_above_0.4_and_0.6": True}
    got = findings({"drop_percent": clear, "paper_checks": checks})
    assert [f.verdict for f in got] == [stats.REPRODUCED] * 3
    noisy = {**clear, "0.2": _s(-1.7, -1.0, -1.3), "0.8": _s(-1.1, 2.1, 3.0)}
    res = {"drop_percent": noisy, "paper_checks": {**checks, "0.0_and_0.2_cost_most": False}}
    costs, top, late = findings(res)
    assert costs.verdict == stats.OPPOSITE_SIGNIFICANT  # 0.2 s raises the reward, all seeds
    assert top.verdict == stats.OPPOSITE_SIGNIFICANT  # 0.2 s below 0.4 s and 0.6 s
    assert late.verdict == stats.OPPOSITE  # 0.8 s: mean 1.3 below 0.6 s's 2, inside the noise


def test_the_occlusion_path_replaces_only_the_occluded_horizons_with_normaliser_samples():
    from lab.learning.occlusion import occlude_wrench, occlusion_columns

    mean, std = torch.arange(30.0), torch.full((30,), 0.5)

    class Pol:
        def group_stats(self, g):
            return (mean, std) if g == "wrench_noisy" else None

    x = torch.full((4000, 30), -100.0)
    groups = {"wrench_noisy": x, "proprio": torch.zeros(4000, 3)}
    occlude_wrench(groups, Pol(), [1, 4], np.random.default_rng(0))
    cols = occlusion_columns([1, 4])
    assert cols.tolist() == [*range(6, 12), *range(24, 30)]
    rest = np.setdiff1d(np.arange(30), cols)
    assert torch.all(x[:, rest] == -100.0) and torch.all(groups["proprio"] == 0.0)
    torch.testing.assert_close(x[:, cols].mean(0), mean[cols], atol=0.05, rtol=0)
    torch.testing.assert_close(x[:, cols].std(0), std[cols], atol=0.03, rtol=0)
    with pytest.raises(ValueError, match="0-4"):
        occlusion_columns([5])


CALLS: list[tuple] = []
FAIL_AT: set[int] = set()


def _counted(x: int, scale: float) -> dict:
    CALLS.append((x, scale))
    if x in FAIL_AT:
        raise RuntimeError(f"job {x} interrupted")
    return {"y": x * scale, "pair": (x, scale), "f": np.float64(x / 3)}


def test_a_stopped_experiment_goes_on_from_its_finished_jobs(tmp_path):
    from lab.experiments.common import ExperimentContext, JobCache, job_key, run_jobs, spread

    ctx = ExperimentContext(workers=1, out=tmp_path, progress=False)
    jobs = [(x, 2.0) for x in range(4)]
    CALLS.clear()
    FAIL_AT.add(2)
    with pytest.raises(RuntimeError, match="job 2 interrupted"):
        run_jobs(_counted, jobs, ctx, "exp")
    FAIL_AT.clear()
    assert len(list((tmp_path / "exp" / "jobs").glob("*.json"))) == 2  # jobs 0 and 1
    CALLS.clear()
    ctx = ExperimentContext(workers=1, out=tmp_path, progress=False)
    first = run_jobs(_counted, jobs, ctx, "exp")
    assert CALLS == [(2, 2.0), (3, 2.0)]  # only the unfinished ones ran
    assert ctx.reused["exp"]["reused"] == 2 and ctx.reused["exp"]["computed"] == 2
    assert first[3] == {"y": 6.0, "pair": [3, 2.0], "f": 1.0}  # as JSON reads it back
    CALLS.clear()
    again = run_jobs(_counted, [*jobs, (1, 3.0)], ctx, "exp")
    assert again[:4] == first and again[4]["y"] == 3.0
    assert CALLS == [(1, 3.0)]  # other arguments: another job
    # an unreadable job file is recomputed, and --fresh recomputes everything
    cache = JobCache(tmp_path / "exp" / "jobs")
    key = job_key(_counted, jobs[0], cache.digest(jobs[0]), cache.code)[0]
    (tmp_path / "exp" / "jobs" / f"{key}.json").write_text("{truncated")
    CALLS.clear()
    assert run_jobs(_counted, jobs, ctx, "exp") == first and len(CALLS) == 1
    CALLS.clear()
    fresh = ExperimentContext(workers=1, out=tmp_path, progress=False, fresh=True)
    assert run_jobs(_counted, jobs, fresh, "exp") == first and len(CALLS) == 4
    # worker processes store the same records
    par = ExperimentContext(workers=2, out=tmp_path, progress=False)
    got = run_jobs(spread, [([1.0, 3.0],), ([2.0, 6.0],)], par, "par")
    assert got == [spread([1.0, 3.0]), spread([2.0, 6.0])]
    assert len(list((tmp_path / "par" / "jobs").glob("*.json"))) == 2
    assert run_jobs(spread, [([2.0, 6.0],)], par, "par") == got[1:]
    assert par.reused["par"]["reused"] == 1


def test_a_retrained_policy_invalidates_the_finished_jobs_that_name_it(tmp_path):
    from lab.experiments.common import ExperimentContext, JobCache, job_key, policies_digest

    for name in ("ours", "no_wrench"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "policy.pt").write_bytes(b"weights-1")
    manifest = {"ours": {"path": "ours"}, "no_wrench": {"path": "no_wrench"}}
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    before = policies_digest(tmp_path)
    ours_before = policies_digest(tmp_path, ["ours", "flat"])  # "flat" names no policy
    assert policies_digest(tmp_path) == before
    assert ours_before == policies_digest(tmp_path, ["ours"]) != before
    (tmp_path / "ours" / "policy.pt").write_bytes(b"weights-2")
    after = policies_digest(tmp_path)
    assert after != before and policies_digest(tmp_path, ["ours"]) != ours_before
    assert job_key(_counted, (1, 2.0), before, "c")[0] != job_key(_counted, (1, 2.0), after, "c")[0]
    assert job_key(_counted, (1, 2.0), after, "c")[0] != job_key(_counted, (2, 2.0), after, "c")[0]
    # through the cache: retraining no_wrench reruns its job only; a manifest change of
    # ours (its description) reruns the jobs that name ours
    ctx = ExperimentContext(workers=1, out=tmp_path / "results", progress=False)
    jobs = [("ours", 1.0), ("no_wrench", 1.0), ("ours", 2.0)]
    cache = JobCache(ctx.out / "exp" / "jobs", tmp_path)
    for job in jobs:
        cache.put(_named, job, _named(*job), 0.1)
    assert all(cache.get(_named, job) for job in jobs)
    (tmp_path / "no_wrench" / "policy.pt").write_bytes(b"weights-2")
    cache = JobCache(ctx.out / "exp" / "jobs", tmp_path)
    assert [cache.get(_named, job) is not None for job in jobs] == [True, False, True]
    manifest["ours"]["description"] = "re-shipped"
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    cache = JobCache(ctx.out / "exp" / "jobs", tmp_path)
    assert [cache.get(_named, job) is not None for job in jobs] == [False, False, False]


def test_a_change_to_the_simulation_code_invalidates_every_finished_job(tmp_path, monkeypatch):
    """``experiment_code`` follows the loop's and the experiments' modules, not the
    viewer's or the reporting's; the job cache keys on it."""
    import lab.experiments.common as common
    from lab.paths import experiment_code

    files = ["lab/deploy/sim.py", "lab/experiments/push.py", "lab/experiments/report.py",
             "lab/app/viewer.py", "scenes/flat.toml", "policies/base_model.json"]  # fmt: skip
    for rel in files:
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("1")
    seen = {experiment_code(tmp_path)}
    for rel, counts in zip(files, (True, True, False, False, True, True), strict=True):
        (tmp_path / rel).write_text("2")
        now = experiment_code(tmp_path)
        assert (now not in seen) == counts, rel
        seen.add(now)
    cache = common.JobCache(tmp_path / "jobs", tmp_path)
    cache.put(_named, ("ours", 1.0), _named("ours", 1.0), 0.1)
    assert common.JobCache(tmp_path / "jobs", tmp_path).get(_named, ("ours", 1.0))
    monkeypatch.setattr(common, "experiment_code", lambda: "another")
    assert common.JobCache(tmp_path / "jobs", tmp_path).get(_named, ("ours", 1.0)) is None


def _named(policy: str, x: float) -> dict:
    return {"policy": policy, "x": x}


def test_every_experiment_is_a_cli_choice():
    from typing import get_args

    from lab.experiments.__main__ import Name

    assert set(get_args(Name)) == {"all", "report", *EXPERIMENTS}


@pytest.mark.slow
def test_a_reduced_push_comparison_is_deterministic_and_ours_holds_at_least_no_wrench():
    from lab.experiments.push import push_job

    ours = push_job("ours", "side", True)
    again = push_job("ours", "side", True)
    naive = push_job("no_wrench", "side", True)
    assert ours == again
    print(f"side push withstood: ours {ours['withstood_N']} N, no_wrench {naive['withstood_N']} N")
    assert ours["withstood_N"] >= naive["withstood_N"] > 0.0


@pytest.mark.slow
def test_all_experiments_run_quick_and_write_their_results(tmp_path):
    from lab.paths import experiment_code

    out = tmp_path / "results"
    r = subprocess.run(
        [sys.executable, "-m", "lab.experiments", "all", "--quick", "--out", str(out)],
        capture_output=True, text=True, timeout=2400,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    report = (out / "REPORT.md").read_text()
    code = experiment_code()
    assert f"Every experiment's jobs ran job code `{code}`" in report
    for name in EXPERIMENTS:
        doc = json.loads((out / name / "result.json").read_text())
        assert doc["quick"] and doc["experiment"] == name and doc["commit"]
        assert doc["jobs"]["code"] == code
        assert (out / name / "plot.png").stat().st_size > 5000, name
        assert f"## {name}:" in report, name
    assert "Not run yet" not in report


def _digests(root) -> dict[str, str]:
    import hashlib

    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}  # fmt: skip


@pytest.mark.slow
def test_a_quick_run_leaves_the_committed_results_untouched():
    """``--quick`` without ``--out`` writes its result and report under
    ``QUICK_RESULTS_DIR``; every file under ``results/`` keeps its bytes; ``--quick --out
    results`` is refused with a message naming the default."""
    from lab.experiments.__main__ import output_dir
    from lab.paths import QUICK_RESULTS_DIR, RESULTS_DIR

    before = _digests(RESULTS_DIR)
    r = subprocess.run([sys.executable, "-m", "lab.experiments", "teacher_curves", "--quick"],
                       capture_output=True, text=True, timeout=600)  # fmt: skip
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert _digests(RESULTS_DIR) == before
    doc = json.loads((QUICK_RESULTS_DIR / "teacher_curves" / "result.json").read_text())
    assert doc["quick"] and (QUICK_RESULTS_DIR / "REPORT.md").exists()
    assert output_dir(False, None) == RESULTS_DIR and output_dir(True, None) == QUICK_RESULTS_DIR
    r = subprocess.run(
        [sys.executable, "-m", "lab.experiments", "teacher_curves", "--quick", "--out",
         str(RESULTS_DIR)], capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert r.returncode != 0 and "never replaces the full results" in r.stderr, r.stderr


def test_occlusion_drops_average_over_env_seeds_and_all_five_is_judged_apart():
    """Each policy's drop is taken against its unoccluded run of the same env seed, then
    averaged over the env seeds; "all" (the five occluded at once) stays out of the
    paper's three readings and gets its own finding."""
    from lab.experiments.common import spread
    from lab.experiments.occlusion import _drops, findings

    rows = []
    for pol, scale in (("ours", 1.0), ("ours_s1", 1.1)):
        for e, base in ((0, 10.0), (1, 20.0)):
            for k, drop in (("none", 0.0), ("0.0", 10.0), ("0.2", 8.0), ("0.4", 2.0),
                            ("0.6", 3.0), ("0.8", 4.0), ("all", 30.0)):  # fmt: skip
                v = base * (1.0 - scale * drop / 100.0) if e == 0 else base * (1.0 - drop / 100.0)
                rows.append({"policy": pol, "env_seed": e, "occluded_s": k, "mean_step_reward": v})
    d = _drops(rows, ["ours", "ours_s1"])
    assert d["0.0"] == pytest.approx([10.0, 10.5]) and d["all"] == pytest.approx([30.0, 31.5])
    summary = {k: spread(v) for k, v in d.items()}
    checks = {"0.0_and_0.2_cost_most": True, "0.8_above_0.4_and_0.6": True}
    got = findings({"drop_percent": summary, "paper_checks": checks})
    assert len(got) == 4 and "all 30.8 %, 0.0 s 10.2 %" in got[3].ours
    assert got[3].verdict == stats.REPRODUCED and "all" not in got[0].ours


def test_the_experiments_compare_students_of_the_shipped_teacher_one_per_seed(tmp_path):
    """``pick`` takes each variant's seeds distilled from ``teacher``: ``ours_calm`` (a
    student of ``teacher_calm``, recorded as variant ``ours`` seed 0) stays out, and no
    (variant, seed) pair appears twice."""
    from lab.experiments.common import ExperimentContext, pick

    ctx = ExperimentContext(False, [], [], 1, tmp_path)
    got = pick(ctx, ("ours", "no_wrench", "instantaneous"))
    names = [p.name for p in got]
    assert "ours" in names and "ours_calm" not in names, names
    pairs = [(p.variant, p.seed) for p in got]
    assert len(pairs) == len(set(pairs)), pairs
    assert {p.teacher for p in got} == {"teacher"}


def test_the_shoulder_rotation_drops_the_end_effector_cost_on_a_standing_base_too():
    """Experiment ``decoded`` commands the shoulder, not the hand: its MPC has no
    end-effector weight whether the base may walk or stands (held, or pinned), and the
    joints' speed is weighted alike in both."""
    from lab.control.mpc import MpcWeights
    from lab.experiments.decoded import Q_DEV, shoulder_mpc_config

    W = shoulder_mpc_config().weights
    assert W.ee == W.ee_station == W.ee_terminal == 0.0
    assert W.omega_station == W.omega == MpcWeights().omega
    assert W.q_dev == Q_DEV
