"""Shipping a run into policies/ and loading it back for inference."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest
import torch

from lab.learning.manifest import available_policies, snapshot_name
from lab.learning.policy import PolicyLoadError, load_policy
from lab.learning.ship import ship
from tests.test_app import make_tiny_policy


def test_ship_then_load_gives_the_same_actions(tmp_path):
    run = make_tiny_policy(tmp_path, run="tiny")
    before = load_policy(run)
    assert before.iteration == 5  # "iter" 4 saved: five iterations done
    dst = ship("tiny", "teacher", "a test teacher", root=tmp_path)
    after = load_policy(dst)
    from tensordict import TensorDict

    layout = after.layout
    torch.manual_seed(1)
    x = TensorDict(
        {g: torch.randn(3, sum(w for _, w in t)) for g, t in layout.items()}, batch_size=[3]
    )
    torch.testing.assert_close(before(x), after(x))
    cfg = json.loads((dst / "config.json").read_text())
    assert cfg["shipped"]["run"] == "tiny" and "observation_layout" in cfg
    assert set(torch.load(dst / "policy.pt", weights_only=False)) == {"actor_state_dict", "iter"}
    entries = available_policies(tmp_path)
    assert entries["teacher"].description == "a test teacher"
    assert snapshot_name("tiny") in entries and entries[snapshot_name("tiny")].snapshot


def test_ship_and_load_reject_bad_input(tmp_path):
    with pytest.raises(ValueError, match="is 'nope' a training run"):
        ship("nope", "x", "", root=tmp_path)
    make_tiny_policy(tmp_path, run="tiny")
    with pytest.raises(ValueError, match="invalid policy name"):
        ship("tiny", "a/b", "", root=tmp_path)
    with pytest.raises(ValueError, match=r"must be a \.pt file name"):
        ship("tiny", "x", "", root=tmp_path, checkpoint="../../tiny/latest.pt")
    with pytest.raises(ValueError, match=r"no snap\.pt"):
        ship("tiny", "x", "", root=tmp_path, checkpoint="snap.pt")
    with pytest.raises(PolicyLoadError, match=r"no policy\.pt or latest\.pt"):
        load_policy(tmp_path)


def _report(no_fall=0.97, err=(0.03, 0.05, 0.09), diag=0.9, lateral=0.3, push=(160, 120, 90)):
    return {
        "rough": {"no_fall_fraction": no_fall, "episodes": 100},
        "flat": {"mean_error_per_speed": list(err), "falls": 0,
                 "diagonal_contact_agreement": diag, "lateral_contact_agreement": lateral},
        "push": {m: {"max_force_withstood_N": f, "max_force_withstood_from_onset_N": f - 10}
                 for m, f in zip(("announced", "reactive", "hidden"), push, strict=True)},
    }  # fmt: skip


def test_success_criteria_are_judged_by_each_threshold():
    from lab.eval.teacher import criteria

    assert criteria(_report())["all"]
    assert not criteria(_report(no_fall=0.94))["rough"]
    assert not criteria(_report(err=(0.05, 0.11)))["tracking"]
    assert not criteria(_report(diag=0.7))["trot"]
    assert not criteria(_report(diag=0.85, lateral=0.6))["trot"]  # a pace/bound, not a trot
    assert not criteria(_report(push=(140, 100, 80)))["push"]
    assert not criteria(_report(push=(160, 160, 100)))["push"]  # announcing must help
    assert not criteria(_report(push=(160, 120, 160)))["push"]
    assert not criteria(_report(push=(140, 100, 80)))["all"]


def test_evaluations_log_the_cumulative_training_time(tmp_path):
    from lab.eval.evals_csv import EVAL_FIELDS, log_evaluation
    from lab.eval.teacher import criteria
    from lab.learning.progress import cumulative_wall_s

    # two resumed segments (the older clock restarted at each resume)
    rows = [{"iteration": i, "env_steps": 100 * i, "wall_s": w}
            for i, w in ((1, 10.0), (2, 20.0), (3, 5.0), (4, 15.0))]  # fmt: skip
    assert cumulative_wall_s(rows) == [10.0, 20.0, 25.0, 35.0]
    run = tmp_path / "run"
    run.mkdir()
    with open(run / "progress.csv", "w") as f:
        f.write("iteration,env_steps,wall_s\n" + "".join(
            f"{r['iteration']},{r['env_steps']},{r['wall_s']}\n" for r in rows))  # fmt: skip
    from types import SimpleNamespace

    report = _report()
    report["criteria"] = criteria(report)
    ckpt = SimpleNamespace(path=run / "latest.pt", iteration=3)  # saved after iteration 3
    out = log_evaluation(report, ckpt)  # type: ignore[arg-type]
    assert out is not None and out == run / "evals.csv"
    lines = out.read_text().splitlines()
    assert lines[0].split(",") == list(EVAL_FIELDS)
    row = dict(zip(EVAL_FIELDS, lines[1].split(","), strict=True))
    assert (row["iteration"], row["env_steps"], row["train_wall_s"]) == ("3", "300", "25.0")
    assert row["ok_all"] == "1" and row["push_hidden_N"] == "90"
    assert row["push_hidden_onset_N"] == "80"
    # an evals.csv from before the onset columns: its push figures were from the onset
    old_fields = EVAL_FIELDS[: EVAL_FIELDS.index("ok_all") + 1]
    old = dict(zip(EVAL_FIELDS, lines[1].split(","), strict=True))
    (run / "evals.csv").write_text(
        ",".join(old_fields) + "\n" + ",".join(old[k] for k in old_fields) + "\n"
    )
    log_evaluation(report, ckpt)  # type: ignore[arg-type]
    lines = out.read_text().splitlines()
    assert lines[0].split(",") == list(EVAL_FIELDS) and len(lines) == 3
    first = dict(zip(EVAL_FIELDS, lines[1].split(","), strict=True))
    assert (first["push_announced_N"], first["push_announced_onset_N"]) == ("", "160")
    assert dict(zip(EVAL_FIELDS, lines[2].split(","), strict=True)) == row
    # a shipped policy (no progress.csv) that records no training run is not logged
    shipped = SimpleNamespace(path=tmp_path / "policy.pt", iteration=3, config={})
    assert log_evaluation(report, shipped) is None  # type: ignore[arg-type]


def test_resume_trims_progress_rows_past_the_checkpoint(tmp_path):
    from lab.learning.progress import trim_progress

    path = tmp_path / "progress.csv"
    path.write_text("iteration,env_steps,wall_s\n1,10,1.0\n2,20,2.0\n3,30,3.0\n4,4")
    trim_progress(path, 2)  # the checkpoint holds 2 iterations; 3 and a torn row go
    assert path.read_text().splitlines() == ["iteration,env_steps,wall_s", "1,10,1.0", "2,20,2.0"]


def test_fit_decay_recovers_an_exponential_and_rejects_what_is_not_one():
    import numpy as np

    from lab.eval.fit_base_model import fit_decay

    t = np.arange(0.0, 1.5, 0.02)
    assert fit_decay(t, 0.04 * np.exp(-4.0 * t)) == pytest.approx(4.0, rel=1e-9)
    assert fit_decay(t, -0.2 * np.exp(-15.0 * t)) == pytest.approx(15.0, rel=1e-9)
    # only the part before the first sign change (an overshoot) is fitted
    y = np.exp(-5.0 * t) - 0.1
    assert 5.0 < fit_decay(t, y) < 8.0
    assert np.isnan(fit_decay(t, np.zeros_like(t)))
    assert np.isnan(fit_decay(t[:2], np.exp(-t[:2])))
    assert fit_decay(t, np.exp(-40.0 * t)) == pytest.approx(40.0, rel=1e-9)  # fast roll


def test_base_model_fit_is_deterministic_on_the_tiny_policy(tmp_path):
    """The pulsed robots equal the control robot until their pulse (no random input)."""
    from lab.eval.fit_base_model import measure

    policy = load_policy(make_tiny_policy(tmp_path))
    res = measure(policy)
    assert res["pre_pulse_difference"] == 0.0
    assert 0.3 < res["h_des"] < 0.7


def test_training_branches_from_another_run(tmp_path):
    """``--init-from`` starts a run from another run's checkpoint: the iteration count,
    weights and progress rows carry over; the new run's own config (pushes, command
    process) is recorded."""
    import csv
    import json

    from lab.train import TeacherArgs, train_teacher

    common = dict(num_envs=4, steps_per_env=8, save_interval=1, terrain="plane",
                  policies_dir=tmp_path / "p", log_dir=tmp_path / "l")  # fmt: skip
    # a: every command held 4-8 s (the Fig. 8 runs); b, branched from it, the default
    train_teacher(TeacherArgs(run_name="a", iterations=2, commands="held", **common))  # type: ignore[arg-type]
    a = torch.load(tmp_path / "p" / "a" / "latest.pt", weights_only=False)
    # evaluations of a's checkpoints: up to the branch point they carry over
    (tmp_path / "p" / "a" / "evals.csv").write_text("iteration,x\n2,0.5\n7,0.9\n")
    from lab.envs.locomotion.config import RewardWeights

    args = TeacherArgs(run_name="b", iterations=3, init_from=tmp_path / "p" / "a",
                       step_pushes=0.5, rewards=RewardWeights(ang_vel_xy=-1.0),
                       **common)  # type: ignore[arg-type]  # fmt: skip
    train_teacher(args)
    b = torch.load(tmp_path / "p" / "b" / "latest.pt", weights_only=False)
    assert (a["iter"], b["iter"]) == (1, 2)

    def rows(run):
        with open(tmp_path / "p" / run / "progress.csv", newline="") as f:
            return list(csv.DictReader(f))

    ra, rb = rows("a"), rows("b")
    assert [r["iteration"] for r in rb] == ["1", "2", "3"]
    assert rb[:2] == ra
    assert (tmp_path / "p" / "b" / "evals.csv").read_text().split() == ["iteration,x", "2,0.5"]
    assert float(rb[2]["wall_s"]) > float(ra[1]["wall_s"])  # the clock continues
    assert int(rb[2]["env_steps"]) == 3 * 4 * 8
    cfg = json.loads((tmp_path / "p" / "b" / "config.json").read_text())
    assert cfg["env"]["wrench"]["step_pushes"] == 0.5
    assert cfg["env"]["commands"]["changing_prob"] == 0.6
    assert cfg["env"]["rewards"]["ang_vel_xy"] == -1.0  # the fine-tune's own weights
    assert cfg["env"]["rewards"]["orientation"] == RewardWeights().orientation
    cfg_a = json.loads((tmp_path / "p" / "a" / "config.json").read_text())
    assert cfg_a["env"]["commands"]["changing_prob"] == 0.0
    wa, wb = a["actor_state_dict"], b["actor_state_dict"]
    assert any(not torch.equal(wa[k], wb[k]) for k in wa)  # trained on from a's weights
    with pytest.raises(SystemExit, match="no checkpoint"):
        train_teacher(TeacherArgs(run_name="c", init_from=tmp_path / "nope", **common))  # type: ignore[arg-type]
    with pytest.raises(SystemExit, match="step-pushes"):
        train_teacher(TeacherArgs(run_name="d", step_pushes=-1.0, **common))  # type: ignore[arg-type]
    with pytest.raises(SystemExit, match="--rewards: every weight must be a finite number"):
        train_teacher(TeacherArgs(run_name="f", rewards=RewardWeights(torque=math.nan), **common))  # type: ignore[arg-type]
    with pytest.raises(SystemExit, match="--base-inertia: base inertia must be three values in"):
        train_teacher(TeacherArgs(run_name="e", base_inertia=(-1.0, 0.0, 0.0), **common))  # type: ignore[arg-type]


def test_teacher_eval_takes_base_inertia_for_the_survival_test_alone(monkeypatch):
    from lab.eval import teacher

    cases = (
        (["--base-inertia", "1", "1", "1"], "applies to --rough-only"),
        (["--rough-only", "--base-inertia", "-1", "0", "0"], "three values in \\[0, 20\\]"),
    )
    for extra, message in cases:
        argv = ["lab.eval.teacher", "--policy", "policies/teacher", *extra]
        monkeypatch.setattr(sys, "argv", argv)
        with pytest.raises(SystemExit, match=message):
            teacher.main()


def test_running_mean_of_training_curves_skips_missing_values():
    from lab.eval.plot_training import running_mean

    nan = float("nan")
    assert running_mean([1.0, 2.0, nan, 4.0, 5.0], 2) == [1.0, 1.5, 2.0, 4.0, 4.5]
    assert running_mean([3.0, 5.0, 7.0], 1) == [3.0, 5.0, 7.0]
    out = running_mean([nan, nan, 2.0], 3)
    assert out[0] != out[0] and out[2] == 2.0


def test_push_test_applies_the_same_force_in_every_mode():
    """A policy that ignores its inputs (zero action) must respond identically whether the
    push is announced, reactive or hidden: only the observation may differ."""
    import numpy as np

    from lab.eval.teacher import _withstood, announced_push

    zero = lambda obs: torch.zeros(obs.batch_size[0], 16)  # noqa: E731
    forces = np.array([0.0, 60.0])
    runs = {m: announced_push(zero, m, forces) for m in ("announced", "reactive", "hidden")}  # type: ignore[arg-type]
    dev = runs["announced"]["max_lateral_deviation_m"]
    for r in runs.values():
        assert r["max_lateral_deviation_m"] == dev
        assert (
            r["max_lateral_deviation_from_onset_m"]
            == runs["announced"]["max_lateral_deviation_from_onset_m"]
        )
    assert dev[1] > dev[0] + 0.01  # 60 N moves the bare trajectory generator sideways
    assert _withstood(np.array([0.0, 10.0, 20.0, 30.0]), np.array([1, 1, 0, 1], bool)) == 10.0
    assert _withstood(np.array([0.0, 10.0]), np.array([1, 1], bool)) == 10.0
    assert _withstood(np.array([0.0, 10.0]), np.array([0, 1], bool)) == 0.0


def test_training_pushes_are_read_from_the_policy_config():
    from types import SimpleNamespace

    from lab.eval.teacher import training_pushes

    w = {"step_pushes": 0.1, "step_push_force": [30.0, 250.0], "step_push_duration": [0.5, 1.5],
         "step_push_lead": [1.0, 2.0], "scale": 1.0}  # fmt: skip
    got = training_pushes(SimpleNamespace(config={"env": {"wrench": w}}))  # type: ignore[arg-type]
    assert got == {k: w[k] for k in w if k != "scale"}
    off = {"env": {"wrench": {**w, "step_pushes": 0.0}}}
    assert training_pushes(SimpleNamespace(config=off)) == {}  # type: ignore[arg-type]
    assert training_pushes(SimpleNamespace(config={})) == {}  # type: ignore[arg-type]
    shipped = load_policy(Path(__file__).resolve().parent.parent / "policies" / "teacher")
    assert training_pushes(shipped)["step_pushes"] == 0.1


def test_push_response_traces_are_consistent():
    import numpy as np

    from lab.eval.push_response import push_response, summary

    zero = lambda obs: torch.zeros(obs.batch_size[0], 16)  # noqa: E731
    resp = push_response(zero, 60.0)  # type: ignore[arg-type]
    a, h = resp["announced"], resp["hidden"]
    np.testing.assert_array_equal(a["y"], h["y"])  # zero action: observation-independent
    assert a["t"][0] > 0 and np.all(np.diff(a["t"]) > 0) and np.all(np.isfinite(a["roll"]))
    assert abs(a["y"][np.argmin(np.abs(a["t"] - 2.0))]) < 1e-12  # relative to t = 2 s
    s = summary(resp)["announced"]
    assert s["max_displacement_m"] > 0.01
    # the bare trajectory generator falls under it: the trace ends at the fall
    assert s["fell"] and a["t"][-1] < 5.5 and len(a["y"]) == len(a["roll"]) == len(a["t"])


def test_env_config_round_trips_through_json():
    import dataclasses

    from lab.envs.locomotion.config import env_config_from_dict, make_env_config

    cfg = make_env_config(num_envs=3, seed=5)
    cfg.gait = dataclasses.replace(cfg.gait, apex_height=0.09)
    cfg.observations.scan_points = (6, 12)
    back, unknown = env_config_from_dict(json.loads(json.dumps(cfg.to_dict())), play=False)
    assert back == cfg and unknown == []
    assert isinstance(back.observations.groups["proprio"], tuple)
    old = cfg.to_dict()
    old["randomization"]["push_interval"] = 8.0  # a field the code no longer has
    del old["gait"]["apex_height"]  # recorded before the field existed
    back, unknown = env_config_from_dict(old)
    assert unknown == ["randomization.push_interval"]
    assert back.gait.apex_height == make_env_config().gait.apex_height
    assert not back.randomization.enabled  # the evaluation variant by default
    with pytest.raises(ValueError, match="JSON object"):
        env_config_from_dict([1, 2])  # type: ignore[arg-type]


def _tampered(tmp_path: Path, edit) -> Path:
    run = make_tiny_policy(tmp_path)
    cfg_path = run / "config.json"
    cfg = json.loads(cfg_path.read_text())
    edit(cfg)
    cfg_path.write_text(json.dumps(cfg))
    return run


def test_the_controller_runs_a_policy_under_its_recorded_config(tmp_path):
    """The deployment controller takes gait and scan pattern from the checkpoint's record,
    not from today's defaults, and checks the recorded layout term by term."""
    from lab.control.locomotion import LocomotionController
    from lab.robot import build_alma
    from lab.robot.mujoco_model import build_mujoco

    def slower_gait(cfg):
        cfg["env"]["gait"]["base_frequency"] = 1.1

    desc = build_alma("heavy")
    model = build_mujoco(desc, None)
    policy = load_policy(_tampered(tmp_path / "a", slower_gait))
    ctrl = LocomotionController(model, desc, policy)
    assert ctrl.cfg.gait.base_frequency == 1.1
    assert ctrl.tg.frequency[0, 0] == pytest.approx(1.1)

    def wider(cfg):  # a scan pattern the layout does not match any more
        cfg["env"]["observations"]["scan_points"] = [8, 12]

    bad = load_policy(_tampered(tmp_path / "b", wider))
    with pytest.raises(PolicyLoadError, match=r"config.json|latest.pt") as e:
        ctrl.set_policy(bad)
    msg = str(e.value)
    assert "'height_scan'" in msg and "'foot_scan'" in msg and "width" in msg
    assert ctrl.policy is policy and ctrl.cfg.gait.base_frequency == 1.1  # unchanged

    def renamed(cfg):  # a term this code does not have
        cfg["env"]["observations"]["groups"]["proprio"][0] = "joystick"

    with pytest.raises(PolicyLoadError, match="'joystick' is not one this code can produce"):
        ctrl.set_policy(load_policy(_tampered(tmp_path / "c", renamed)))


def test_the_sim_keeps_its_policy_when_a_checkpoint_breaks_the_contract(tmp_path):
    from lab.deploy.sim import AlmaSim

    sim = AlmaSim(arm="heavy", scene="flat")
    good = load_policy(make_tiny_policy(tmp_path / "ok"))
    sim.use_policy(good, "tiny")

    def narrower(cfg):  # the layout no longer fits the weights: the loader refuses it
        layout = cfg["observation_layout"]["proprio"]
        layout[-1][1] = int(layout[-1][1]) + 1

    with pytest.raises(PolicyLoadError, match=r"latest\.pt: weights do not match"):
        load_policy(_tampered(tmp_path / "narrow", narrower))

    def wider_scan(cfg):  # loads, but this code cannot produce its observations
        cfg["env"]["observations"]["scan_points"] = [8, 12]

    bad = load_policy(_tampered(tmp_path / "scan", wider_scan))
    with pytest.raises(PolicyLoadError, match=r"'height_scan', term 0"):
        sim.use_policy(bad, "bad")
    assert sim.policy is good and sim.policy_name == "tiny"
    sim.step(8)
    assert not sim.diverged


def test_push_ratios_are_ratios_of_the_means_with_the_seed_pair_range():
    from lab.eval.students import push_ratios

    lines = push_ratios({("ours", "0"): 200.0, ("ours", "1"): 160.0,
                         ("instantaneous", "0"): 120.0, ("no_wrench", "0"): 0.0})  # fmt: skip
    assert lines == ["announced push, ours : instantaneous = 180 N : 120 N = 150 % "
                     "(seed pairs 133-167 %)"]  # fmt: skip
    assert push_ratios({("ours", "0"): 200.0}) == []


def test_any_env_ppo_or_distillation_setting_comes_from_the_command_line(tmp_path):
    """Nested settings (``--env.*``, ``--ppo.*``, ``--distill.*``) reach the run and are
    recorded in its ``config.json``; an env field a run flag owns, or a setting out of
    range, is refused with the flag or range to use."""
    import json

    import tyro

    from lab.learning.run_args import StudentArgs
    from lab.train import TeacherArgs, train_teacher

    dirs = ["--policies-dir", str(tmp_path / "p"), "--log-dir", str(tmp_path / "l")]
    common = ["--num-envs", "4", "--steps-per-env", "8", "--iterations", "1", "--terrain",
              "plane", *dirs]  # fmt: skip
    nested = ["--env.episode-length-s", "10", "--env.rewards.ang-vel-xy", "-0.3",
              "--ppo.learning-rate", "3e-4", "--ppo.init-std", "0.4"]  # fmt: skip
    args = tyro.cli(TeacherArgs, args=[*common, "--run-name", "n", *nested])
    train_teacher(args)
    cfg = json.loads((tmp_path / "p" / "n" / "config.json").read_text())
    assert cfg["env"]["episode_length_s"] == 10.0 and cfg["env"]["num_envs"] == 4
    assert cfg["env"]["rewards"]["ang_vel_xy"] == -0.3
    assert cfg["runner"]["algorithm"]["learning_rate"] == 3e-4
    assert cfg["runner"]["actor"]["distribution_cfg"]["init_std"] == 0.4
    assert "env" not in cfg["args"]  # recorded once, resolved, under "env"
    s = tyro.cli(StudentArgs, args=["--distill.gradient-length", "6", "--distill.decoder-coef",
                                    "0.25"])  # fmt: skip
    assert (s.distill.gradient_length, s.distill.decoder_coef) == (6, 0.25)
    owned = tyro.cli(TeacherArgs, args=[*common, "--run-name", "m", "--env.num-envs", "8"])
    with pytest.raises(SystemExit, match="--num-envs"):
        train_teacher(owned)
    both = tyro.cli(TeacherArgs, args=[*common, "--run-name", "m", "--rewards.ang-vel-xy", "-1",
                                       "--env.rewards.ang-vel-xy", "-2"])  # fmt: skip
    with pytest.raises(SystemExit, match="not both"):
        train_teacher(both)
    assert not (tmp_path / "p" / "m").exists()  # nothing written for a refused run
    with pytest.raises(SystemExit):  # tyro prints "ppo.learning_rate must be > 0, got -1.0"
        tyro.cli(TeacherArgs, args=["--ppo.learning-rate", "-1"])
