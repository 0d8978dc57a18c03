"""Headless app: ``AlmaSim``'s live loop, live switches, input validation, recording, CLI.

No browser here (``test_browser.py`` drives the page). ``make_tiny_policy`` writes a real,
untrained teacher checkpoint the way ``lab.train`` does, so policy switching is tested
without depending on what ``policies/`` holds.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import lab.deploy.sim as sim_module
from lab.deploy.sim import AlmaSim
from lab.learning.manifest import available_policies, snapshot_name
from lab.recording.signals import ROBOT_TOPICS, read_signals
from lab.robot import ARM_CONFIG_NAMES

REPO = Path(__file__).resolve().parent.parent
ARMS = tuple(a for a in ARM_CONFIG_NAMES if a != "none")
TINY = snapshot_name("tiny")


def make_tiny_policy(root: Path, run: str = "tiny") -> Path:
    """An untrained PPO teacher (one 16-unit hidden layer) whose actions are 0, saved as
    ``lab.train`` saves it: ``root/runs/<run>/latest.pt`` (``runner.alg.save()``) +
    ``config.json`` (runner config and the env's observation layout). Returns the run
    directory."""
    import torch
    from rsl_rl.runners import OnPolicyRunner

    from lab.envs.locomotion.config import make_env_config
    from lab.envs.locomotion.env import LocomotionEnv
    from lab.learning.teacher import teacher_train_cfg

    torch.manual_seed(0)
    env_cfg = make_env_config(num_envs=2, seed=0)
    env_cfg.terrain.mode = "plane"
    env = LocomotionEnv(env_cfg)
    train_cfg = teacher_train_cfg(hidden=(16,))
    runner = OnPolicyRunner(env, train_cfg, log_dir=None, device="cpu")
    # zero action (the output layer's weights and bias): the robot trots in place on the
    # trajectory generator alone instead of flailing under random weights
    last = [m for m in runner.alg.actor.mlp if isinstance(m, torch.nn.Linear)][-1]
    torch.nn.init.zeros_(last.weight)
    torch.nn.init.zeros_(last.bias)
    out = root / "runs" / run
    out.mkdir(parents=True, exist_ok=True)
    torch.save({**runner.alg.save(), "iter": 4}, out / "latest.pt")  # as lab.train saves
    config = {
        "kind": "teacher",
        "env": env_cfg.to_dict(),
        "runner": train_cfg,
        "observation_layout": env.observation_layout(),
        "command": "tests/test_app.py make_tiny_policy",
        "commit": "test",
    }
    (out / "config.json").write_text(json.dumps(config, indent=1, default=str))
    return out


@pytest.fixture(scope="module")
def policy_root(tmp_path_factory) -> Path:
    """``policies/``-like directory: a good checkpoint and three broken ones."""
    root = tmp_path_factory.mktemp("policies")
    good = make_tiny_policy(root)
    for name in ("garbage", "mismatch", "noconfig"):
        (root / "runs" / name).mkdir(parents=True)
    (root / "runs" / "garbage" / "latest.pt").write_bytes(b"this is not a torch file")
    (root / "runs" / "garbage" / "config.json").write_text((good / "config.json").read_text())
    # a config that promises a wider network than the weights hold
    cfg = json.loads((good / "config.json").read_text())
    cfg["runner"]["actor"]["hidden_dims"] = [32]
    (root / "runs" / "mismatch" / "latest.pt").write_bytes((good / "latest.pt").read_bytes())
    (root / "runs" / "mismatch" / "config.json").write_text(json.dumps(cfg))
    (root / "runs" / "noconfig" / "latest.pt").write_bytes((good / "latest.pt").read_bytes())
    return root


@pytest.fixture
def tiny_policies(policy_root, monkeypatch) -> Path:
    """Point the app's policy list at ``policy_root`` instead of the repository's."""
    monkeypatch.setattr(sim_module, "available_policies", lambda: available_policies(policy_root))
    return policy_root


def _assert_finite(sim: AlmaSim) -> None:
    d = sim.data
    assert not sim.diverged
    for name, a in [("qpos", d.qpos), ("qvel", d.qvel), ("ctrl", d.ctrl),
                    ("wrench_pred_b", sim.wrench_pred_b), ("wrench_meas_b", sim.wrench_meas_b),
                    ("command", sim.command)]:  # fmt: skip
        assert np.all(np.isfinite(a)), f"{name} is not finite"


def _base_xy(sim: AlmaSim) -> np.ndarray:
    return sim.base_frame()[0][0:2]


def test_policy_ticks_inside_a_long_step_read_the_mount_wrench_of_that_moment():
    """``step(n)`` with n above the policy's decimation (the viewer steps a frame at a
    time): each policy tick gets the teacher's external wrench from the mount as it is at
    that tick, not as it was when the call began; and the wrench read after the call is
    that of the last step."""
    from lab.dynamics.wrench_prediction import mount_wrench_mujoco

    sim = AlmaSim("heavy", "flat", "teacher")
    sim.step(40)
    seen, fresh = [], []
    step = sim.loco.step

    def spy(data, inp):
        seen.append(np.array(inp.external_wrench_b))
        fresh.append(mount_wrench_mujoco(sim.desc, sim.model, data) + sim.external_wrench_b())
        return step(data, inp)

    sim.loco.step = spy  # type: ignore[method-assign]
    sim.step(3 * sim.decimation + 1)  # ticks at its steps 0, 4, 8, 12
    assert len(seen) == 4 and np.abs(np.diff(np.array(fresh), axis=0)).max() > 0.1
    np.testing.assert_array_equal(np.array(seen), np.array(fresh))
    np.testing.assert_array_equal(
        sim.wrench_meas_b, mount_wrench_mujoco(sim.desc, sim.model, sim.data)
    )


def test_heavy_arm_stands_and_predicts_the_wrench_it_exerts():
    sim = AlmaSim("heavy", "flat")
    t0 = time.perf_counter()
    sim.step(400)  # 2 s at 200 Hz: MPC at 100 Hz, wrench prediction at 50 Hz
    print(f"headless real-time factor (heavy, stand): {2.0 / (time.perf_counter() - t0):.1f}")
    _assert_finite(sim)
    assert sim.time == pytest.approx(2.0)
    assert not sim.fallen and 0.45 < sim.base_frame()[0][2] < 0.56
    assert sim.stats.mpc_status == "ok" and sim.plan is not None
    # holding still, the MPC's predicted wrench at t+0 is the one MuJoCo measures at the
    # mount: the 10.4 kg arm (7.4 + 3 kg end-effector) hangs ~102 N on the base
    assert sim.wrench_meas_b[2] == pytest.approx(-101.0, abs=5.0)
    np.testing.assert_allclose(sim.wrench_pred_b[0, 0:3], sim.wrench_meas_b[0:3], atol=3.0)
    np.testing.assert_allclose(sim.wrench_pred_b[0, 3:6], sim.wrench_meas_b[3:6], atol=1.5)


@pytest.mark.slow
def test_arm_switch_rebuilds_live_and_keeps_the_base_in_place():
    sim = AlmaSim("heavy", "flat")
    sim.step(600)  # settle the spawn drop
    masses = {}
    for arm in ("light", "long", "wrist", "brick", "heavy"):
        xy = _base_xy(sim)
        old = sim.arm
        sim.set_arm(arm)
        assert sim.arm == arm and sim.stats.events[-1][1:] == ("arm", {"from": old, "to": arm})
        np.testing.assert_allclose(_base_xy(sim), xy, atol=0.01, err_msg=arm)
        sim.step(40)
        _assert_finite(sim)
        np.testing.assert_allclose(_base_xy(sim), xy, atol=0.01, err_msg=arm)
        # the rebuilt robot is set down level at spawn height with its feet under the
        # base (not where they stood), sways back ~4 cm while the stance PD settles under
        # the arm's weight and ends 1-3 cm behind, as after a fresh spawn
        sim.step(560)
        _assert_finite(sim)
        assert not sim.fallen, arm
        np.testing.assert_allclose(_base_xy(sim), xy, atol=0.03, err_msg=arm)
        masses[arm] = float(sim.model.body_mass.sum())
    # the models really differ: the heavy arm's 3 kg end-effector, the light arm has none
    assert masses["heavy"] - masses["light"] == pytest.approx(3.0, abs=0.01)
    assert len(set(np.round(list(masses.values()), 3))) >= 4


def test_policy_switch_runs_a_checkpoint_and_back_to_stand(tiny_policies):
    sim = AlmaSim("heavy", "flat")
    assert TINY in sim.policy_names() and sim.policy_names()[0] == AlmaSim.STAND
    sim.step(100)
    sim.set_policy(TINY)
    assert sim.policy is not None and sim.loco.policy is sim.policy
    assert sim.policy.path == tiny_policies / "runs" / "tiny" / "latest.pt"
    assert sim.stats.events[-1][1:] == ("policy", {"from": AlmaSim.STAND, "to": TINY})
    sim.step(100)
    _assert_finite(sim)
    # the policy runs the gait (zero residuals): the leg targets leave the PD stance
    from lab.envs.locomotion.gait import NOMINAL_Q

    legs = sim.loco.idx.leg_actuators
    assert np.abs(sim.data.ctrl[legs] - NOMINAL_Q).max() > 0.01
    sim.set_policy(AlmaSim.STAND)
    assert sim.policy is None and sim.loco.policy is None
    sim.step(20)
    _assert_finite(sim)
    # the stance PD with its added damping, applied at every physics step:
    # q* = q_nom - (d / k_p) q'
    from lab.control.locomotion import STAND_DAMPING
    from lab.robot import constants as C

    gain = STAND_DAMPING / C.LEG_KP
    for _ in range(3):
        qd = sim.data.qvel[sim.loco.idx.layout.leg_v].copy()
        sim.step(1)
        np.testing.assert_allclose(sim.data.ctrl[legs], NOMINAL_Q - gain * qd, atol=1e-12)


@pytest.mark.parametrize(
    ("run", "reason"),
    [
        ("garbage", "not a readable checkpoint"),
        ("mismatch", "weights do not match the recorded config"),
        ("noconfig", "config.json"),
    ],
)
def test_a_broken_checkpoint_keeps_the_previous_policy(tiny_policies, run, reason):
    sim = AlmaSim("heavy", "flat")
    sim.set_policy(TINY)
    running = sim.policy
    with pytest.raises(ValueError, match=reason):
        sim.set_policy(snapshot_name(run))
    assert sim.policy is running and sim.loco.policy is running and sim.policy_name == TINY
    sim.step(40)
    _assert_finite(sim)


def _bad_inputs() -> list[tuple[str, Callable[[AlmaSim], object], str]]:
    nan, inf = float("nan"), float("inf")
    z = np.zeros(3)
    return [
        ("target NaN", lambda s: s.set_target(np.array([nan, 0, 1])), "3 finite numbers"),
        ("target inf", lambda s: s.set_target(np.array([0, inf, 1])), "3 finite numbers"),
        ("target 2-D", lambda s: s.set_target(np.array([0.5, 0.0])), "3 finite numbers"),
        ("command fast", lambda s: s.set_manual_command(np.array([0.6, 0, 0])), "out of range"),
        ("command yaw", lambda s: s.set_manual_command(np.array([0, 0, -0.7])), "out of range"),
        ("command NaN", lambda s: s.set_manual_command(np.array([0, nan, 0])), "3 finite"),
        ("command 4-D", lambda s: s.set_manual_command(np.zeros(4)), "3 finite"),
        ("push NaN", lambda s: s.start_push(np.array([nan, 0, 0]), 1.0), "finite 3-D force"),
        ("push huge", lambda s: s.start_push(np.array([0, 2000.0, 0]), 1.0), "at most 1000 N"),
        ("push 0 s", lambda s: s.start_push(z + 50, 0.0), r"duration in \(0, 10\]"),
        ("push NaN s", lambda s: s.start_push(z + 50, nan), "duration"),
        ("push early", lambda s: s.start_push(z + 50, 1.0, announce_s=3.0), "announce"),
        ("push in the past", lambda s: s.start_push(z + 50, 1.0, delay_s=-1.0), "delay"),
        ("occlusion", lambda s: s.set_occlusion(np.zeros(4)), "5 flags"),
        ("arm", lambda s: s.set_arm("foo"), "unknown arm configuration 'foo'; valid: .*heavy"),
        ("arm none", lambda s: s.set_arm("none"), "unknown arm configuration"),
        ("scene", lambda s: s.set_scene("moon"), "unknown scene 'moon'; valid: .*flat"),
        ("policy", lambda s: s.set_policy("nope"), "unknown policy 'nope'; available"),
    ]


def test_bad_inputs_are_rejected_and_the_sim_keeps_running():
    sim = AlmaSim("heavy", "flat")
    sim.step(20)
    target, asked = sim.target_w.copy(), sim.target_asked_w.copy()
    for label, call, message in _bad_inputs():
        with pytest.raises(ValueError, match=message):
            call(sim)
        # nothing half-applied
        assert sim.arm == "heavy" and sim.scene == "flat", label
        assert sim.manual_command is None and sim.push is None, label
        assert sim.policy is None and not sim.occlusion.any(), label
        np.testing.assert_array_equal(sim.target_w, target, err_msg=label)
        np.testing.assert_array_equal(sim.target_asked_w, asked, err_msg=label)
        sim.step(4)
        _assert_finite(sim)
    # the messages name what is allowed
    with pytest.raises(ValueError) as e:
        sim.set_arm("foo")
    assert all(a in str(e.value) for a in ARMS)
    # an out-of-reach (finite) target is accepted and tracked at its closest point
    gap = sim.set_target(np.array([5.0, 0.0, 1.0]))
    assert gap > 3.0 and np.linalg.norm(sim.target_w - sim.ee_w) < 1.2
    sim.step(20)
    _assert_finite(sim)


def test_a_diverged_sim_is_detected_and_reset_recovers(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warning to ./MUJOCO_LOG.TXT
    sim = AlmaSim("heavy", "flat")
    sim.step(10)
    sim.data.qvel[0] = float("nan")  # what a blown-up solver step leaves behind
    sim.step(10)
    assert sim.diverged
    sim.reset()
    assert not sim.diverged and sim.stats.events[-1][1] == "reset"
    sim.step(40)
    _assert_finite(sim)


def test_mpc_moves_the_end_effector_to_a_reachable_target():
    sim = AlmaSim("heavy", "flat")  # no policy: the legs hold the PD stance
    sim.step(100)
    gap = sim.set_target(sim.ee_w + np.array([0.1, 0.15, -0.15]))
    assert gap < 0.01  # reachable: IK keeps the target where it was asked
    d0 = float(np.linalg.norm(sim.ee_w - sim.target_w))
    distances = []
    for _ in range(4):  # 4 x 0.5 s
        sim.step(100)
        distances.append(float(np.linalg.norm(sim.ee_w - sim.target_w)))
    _assert_finite(sim)
    assert d0 > 0.2
    assert distances[0] < 0.6 * d0 and distances[-1] < 0.3 * d0, (d0, distances)


def test_a_far_target_is_reachable_by_walking_only_when_a_policy_walks(tiny_policies):
    sim = AlmaSim("heavy", "flat")
    far = sim.base_frame()[0] + np.array([2.0, 0.5, 0.1])
    d_stand = sim.set_target(far)  # standing: clamped to the arm's reach
    near = sim.target_w.copy()
    assert d_stand > 0.8
    sim.set_policy(TINY)
    d_walk = sim.set_target(far)  # walking: only the height band limits it
    assert d_walk < 0.05, d_walk
    np.testing.assert_allclose(sim.target_w, far, atol=0.05)
    assert np.linalg.norm(sim.target_w - near) > 0.8
    # the MPC asks the policy to walk towards it
    from lab.deploy.sim import COMMAND_SLEW

    cmds = []
    for _ in range(25):  # 25 policy steps (0.5 s)
        sim.step(sim.decimation)
        cmds.append(sim.command.copy())
    cmd = sim.command
    assert cmd[0] > 0.1 and np.all(np.isfinite(cmd)), cmd
    # the command ramps at the slew limit, never jumps (the policy falls under flips)
    steps = np.abs(np.diff(np.array(cmds), axis=0))
    assert np.all(steps <= COMMAND_SLEW * 0.02 + 1e-12), steps.max(axis=0)
    # a manual command takes the base from the MPC: the same target is re-clamped to the
    # arm's reach at once, and released again with the command
    sim.set_manual_command(np.zeros(3))
    assert sim.stats.target_distance_m > 0.8
    sim.set_manual_command(None)
    assert sim.stats.target_distance_m < 0.05
    sim.set_policy(AlmaSim.STAND)  # standing: out of reach again
    assert sim.stats.target_distance_m > 0.8


def test_a_clamped_target_is_projected_again_as_the_base_walks(tiny_policies):
    """With a walking policy, a target the IK clamped (here: 1.5 m above the arm's band)
    gets its reachable point found again every 0.5 s from where the base is, without
    counting as a move of the target; without a walking policy, or once reachable, not."""
    from lab.deploy.targeting import REPROJECT_S

    sim = AlmaSim("heavy", "flat")
    sim.set_policy(TINY)
    calls = []
    real = sim._reachable
    sim._reachable = lambda p: calls.append(sim.time) or real(p)  # type: ignore[method-assign]
    high = sim.base_frame()[0] + np.array([1.0, 0.0, 1.5])
    assert sim.set_target(high) > 0.3
    calls.clear()
    sim.step(round(1.2 / sim.model.opt.timestep))
    assert len(calls) == 2 and np.all(np.diff(calls) >= REPROJECT_S - 1e-9), calls
    assert not np.any(sim.target_vel_w)  # not a drag: no preview
    assert sim.stats.target_distance_m > 0.3
    sim.set_policy(AlmaSim.STAND)
    calls.clear()
    sim.step(round(1.2 / sim.model.opt.timestep))
    assert calls == []


@pytest.mark.slow
def test_recorder_writes_a_readable_session(tmp_path):
    from mcap.reader import make_reader

    from lab.recording.recorder import Recorder
    from lab.recording.scene_file import read_viser

    sim = AlmaSim("heavy", "flat")
    rec = Recorder(tmp_path / "rec", sim, f_scale=0.01, t_scale=0.002)
    for k in range(12):
        sim.step(7)
        if k == 6:
            sim.set_arm("light")
        rec.log()
    assert rec.close(wait=True).returncode == 0
    # a cleanly stopped log opens in the standard reader's indexed mode
    with open(tmp_path / "rec" / "signals.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == 12 * len(ROBOT_TOPICS) + 1
    scene = read_viser(tmp_path / "rec" / "scene.viser")
    msgs = [m for _, m in scene["messages"]]
    assert sum(m["type"] == "ArrowMessage" and m["name"] == "/wrench" for m in msgs) == 12
    assert any(m["type"] == "LineSegmentsMessage" and m["name"] == "/plan" for m in msgs)
    files = {p.name: p.stat().st_size for p in (tmp_path / "rec").iterdir()}
    assert files.keys() >= {"signals.mcap", "scene.viser", "meta.json"}
    assert files["scene.viser"] > 0
    meta = json.loads((tmp_path / "rec" / "meta.json").read_text())
    assert meta["arm"] == "heavy" and meta["policy"] == AlmaSim.STAND
    msgs = list(read_signals(tmp_path / "rec" / "signals.mcap"))
    by_topic: dict[str, list[dict]] = {}
    for topic, m in msgs:
        by_topic.setdefault(topic, []).append(m)
    assert set(by_topic) == {*ROBOT_TOPICS, "/event"}
    for topic in ROBOT_TOPICS:  # one message per frame, in time order
        times = [m["t"] for m in by_topic[topic]]
        assert len(times) == 12 and np.all(np.diff(times) > 0), topic
    assert by_topic["/event"] == [
        {"t": pytest.approx(7 * 7 * 0.005), "kind": "arm",
         "detail": {"from": "heavy", "to": "light"}}
    ]  # fmt: skip
    state = by_topic["/state"][-1]
    assert len(state["q_legs"]) == 12 and len(state["q_arm"]) == 4
    assert np.array(by_topic["/wrench/predicted"][-1]["wrench_base"]).shape == (5, 6)


@pytest.mark.slow
def test_recording_holds_no_frames_in_memory(tmp_path):
    """The live recorder streams every frame to disk: the Python memory of a recording
    session (sim step + recorder frame) grows by less than 100 bytes per frame over 1500
    frames (a 60-minute recording at 30 frames/s: < 11 MB). The chunks are flushed by
    hand at the two measurements (no chunk in flight), not by the wall clock, whose
    chunk indexes would make the figure depend on this machine's frame rate."""
    import tracemalloc

    from lab.recording.recorder import Recorder

    sim = AlmaSim("heavy", "flat")
    rec = Recorder(tmp_path / "rec", sim, flush_every_s=1e9)

    def frames(n: int) -> None:
        for _ in range(n):
            sim.step(1)
            rec.log()

    frames(100)  # caches and first allocations
    tracemalloc.start()
    frames(200)
    rec.signals.flush()  # no chunk in flight at either measurement
    before = tracemalloc.get_traced_memory()[0]
    frames(1500)
    rec.signals.flush()
    after = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    rec.signals.close()
    per_frame = (after - before) / 1500
    assert per_frame < 100, f"{per_frame:.0f} bytes per frame"
    assert sum(t == "/state" for t, _ in read_signals(tmp_path / "rec" / "signals.mcap")) == 1800


def _app_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "app.py", *args], cwd=REPO, capture_output=True, text=True, timeout=120
    )


@pytest.mark.slow
def test_cli_rejects_an_unknown_arm_listing_the_valid_ones():
    out = _app_cli("--arm", "foo")
    assert out.returncode != 0
    assert "unknown arm configuration 'foo'" in out.stderr
    assert all(a in out.stderr for a in ARMS), out.stderr
    assert "Traceback" not in out.stderr
    out = _app_cli("--mpc-worker", "gpu")
    assert out.returncode != 0 and "Traceback" not in out.stderr
    assert "--mpc-worker" in out.stderr and "process" in out.stderr and "thread" in out.stderr


@pytest.mark.slow
def test_the_app_is_one_command_three_ways():
    """``alma-lab`` (the installed console script), ``python -m lab`` and ``python app.py``
    run the same CLI: each rejects a bad port with the same message and no traceback."""
    from importlib.metadata import entry_points

    (ep,) = [e for e in entry_points(group="console_scripts") if e.name == "alma-lab"]
    assert ep.value == "lab.app.cli:cli"
    from lab.app.cli import cli

    assert ep.load() is cli
    for cmd in (["-m", "lab"], ["app.py"]):
        out = subprocess.run([sys.executable, *cmd, "--port", "0"], cwd=REPO,
                             capture_output=True, text=True, timeout=120)  # fmt: skip
        assert out.returncode != 0 and "Traceback" not in out.stderr, (cmd, out.stderr)
        assert "--port must be in 1..65535, got 0" in out.stderr, (cmd, out.stderr)


def test_scene_is_rebuilt_from_the_signal_log_of_a_killed_session(tmp_path):
    """A hard kill leaves signals.mcap without scene.viser; the scene comes back from it."""
    from lab.recording.reconstruct import frames_of, reconstruct
    from lab.recording.recorder import Recorder
    from lab.recording.scene_file import read_viser

    rec_dir = tmp_path / "rec"
    sim = AlmaSim("heavy", "flat")
    rec = Recorder(rec_dir, sim)
    for k in range(10):
        sim.step(7)
        if k == 4:
            sim.set_arm("light")
        rec.log()
    rec.signals.close()  # what a kill leaves: the log, no scene
    assert not (rec_dir / "scene.viser").exists()
    frames = list(frames_of(rec_dir / "signals.mcap"))
    assert len(frames) == 10 and [e["kind"] for f in frames for e in f.events] == ["arm"]
    assert frames[4].events and frames[4].events[0]["detail"]["to"] == "light"  # logged at k=4
    out = reconstruct(rec_dir, use_meshes=False)
    scene = read_viser(out)
    assert scene["durationSeconds"] == pytest.approx(frames[-1].t - frames[0].t)
    # every frame puts the base where the log says; the arrows are drawn every frame
    msgs = [m for _, m in scene["messages"]]
    base = [m["position"] for m in msgs
            if m["type"] == "SetPositionMessage" and m["name"] == "/robot/base"]  # fmt: skip
    logged = [f.state["base_pos"] for f in frames]
    np.testing.assert_allclose(base, logged, atol=1e-9)
    assert sum(m["type"] == "ArrowMessage" and m["name"] == "/wrench" for m in msgs) == 10
    # the arm switch re-added the robot's bodies (the light arm's)
    assert sum(m["type"] == "GlbMessage" and m["name"] == "/robot/base" for m in msgs) == 2
    times = [t for t, _ in scene["messages"]]
    assert np.all(np.diff(times) >= 0)
    with pytest.raises(ValueError, match=r"no signals\.mcap"):
        reconstruct(tmp_path)


def test_hidden_payload_is_felt_at_the_mount_but_not_predicted():
    """2 kg at the end-effector, in MuJoCo only: the force measured at the arm mount grows
    by about the payload's weight (time average over 1.5 s of stance, base nearly level;
    the arm sags and the MPC keeps replanning, so within 25 %), while the prediction
    for a given plan and base attitude is unchanged: it uses the arm's nominal model. The
    setting survives a reset; bad values are refused and the payload stays."""
    from lab.deploy.sim import AlmaSim

    sim = AlmaSim(arm="heavy", scene="flat")
    sim.step(300)  # settle in the stance, the arm holding its posture

    def mean_mount_force(steps: int = 300) -> np.ndarray:
        acc = np.zeros(3)
        for _ in range(steps // 10):
            sim.step(10)
            acc += sim.wrench_meas_b[0:3]
        return acc / (steps // 10)

    before = mean_mount_force()
    plan, R = sim.plan, sim.base_frame()[1]
    assert plan is not None
    pred_before = sim.stack.predictor.predict(plan, R, sim.time)
    sim.set_payload(2.0)
    np.testing.assert_array_equal(sim.stack.predictor.predict(plan, R, sim.time), pred_before)
    sim.step(200)
    after = mean_mount_force()
    assert sim.tilt_deg < 10.0
    dz = after[2] - before[2]  # base frame, the base within 10 deg of level
    assert -1.25 * 2.0 * 9.81 < dz < -0.75 * 2.0 * 9.81, (before, after)
    sim.reset()
    assert sim.payload_kg == 2.0
    assert sim.model.body_mass[sim.model.body("payload").id] == 2.0
    for bad in (-1.0, 5.5, float("nan")):
        with pytest.raises(ValueError, match=r"payload must be a number of kg in \[0, 5\]"):
            sim.set_payload(bad)
    assert sim.payload_kg == 2.0


def test_live_plots_show_the_last_window_in_sim_seconds():
    from types import SimpleNamespace

    from lab.app.plots import NCOL, LivePlots

    plots = object.__new__(LivePlots)
    plots.history = __import__("collections").deque(maxlen=1200)
    plots.window = SimpleNamespace(value=10.0)  # type: ignore[assignment]
    for t in np.arange(0.0, 30.0, 0.1):
        plots.history.append(np.r_[t, np.zeros(NCOL - 1)])
    shown = plots.shown()
    assert shown.shape[1] == NCOL == 28
    assert shown[0, 0] == pytest.approx(19.9, abs=1e-6) and shown[-1, 0] == pytest.approx(29.9)
    plots.window = SimpleNamespace(value=2.0)  # type: ignore[assignment]
    assert plots.shown().shape[0] == 21


def test_the_app_runs_torch_on_one_thread(monkeypatch):
    """``lab.app.viewer.run`` sets torch to one intra-op thread before the viewer (and its
    policy) is built: a batch of one runs slower on two threads that share the cores."""
    import torch

    import lab.app.viewer as viewer_module

    seen: list[int] = []

    class Stop(Exception):
        pass

    def fake_viewer(cfg):
        seen.append(torch.get_num_threads())
        raise Stop

    before = torch.get_num_threads()
    monkeypatch.setattr(viewer_module, "LabViewer", fake_viewer)
    try:
        torch.set_num_threads(2)
        with pytest.raises(Stop):
            viewer_module.run(viewer_module.ViewerConfig())
        assert seen == [1]
    finally:
        torch.set_num_threads(before)


def _threaded_run(
    target_offset: np.ndarray, worker: str = "thread"
) -> tuple[AlmaSim, list[tuple[float, float]]]:
    sim = AlmaSim("heavy", "flat", mpc_thread=True, mpc_worker=worker)
    sim.step(60)
    sim.set_target(sim.ee_w + target_offset)
    ticks = []  # (sim time at an MPC tick, t0 of the plan in use after it)
    for _ in range(40):
        sim.step(sim.mpc_every)
        ticks.append((sim.time, sim.plan.t0 if sim.plan is not None else float("nan")))
    return sim, ticks


def test_the_mpc_thread_pipelines_plans_one_period_late_and_deterministically():
    """With the MPC in its own thread, each plan is the one started one MPC period
    earlier (it starts from the state copied then), the loop reaches the target as the
    sequential one does, two runs are equal to the bit, and an arm switch with a solve in
    flight discards it and starts over."""
    offset = np.array([0.1, 0.15, -0.15])
    a, ticks = _threaded_run(offset)
    b, _ = _threaded_run(offset)
    np.testing.assert_array_equal(a.data.qpos, b.data.qpos)
    period = a.mpc_every * a.model.opt.timestep
    # the plan in use after a tick's physics steps was started one period before the last
    # tick, i.e. two periods before the time now
    lags = np.array([t - t0 for t, t0 in ticks])
    np.testing.assert_allclose(lags, 2 * period, atol=1e-9)
    seq = AlmaSim("heavy", "flat")
    seq.step(60)
    seq.set_target(seq.ee_w + offset)
    seq.step(40 * seq.mpc_every)
    assert seq.plan is not None and abs((seq.time - seq.plan.t0) - period) < 1e-9
    for sim in (a, seq):
        sim.step(200)
    gap_a = float(np.linalg.norm(a.ee_w - a.target_w))
    gap_s = float(np.linalg.norm(seq.ee_w - seq.target_w))
    assert gap_a < 0.05 and gap_s < 0.05, (gap_a, gap_s)
    assert not np.array_equal(a.data.qpos, seq.data.qpos)  # a different loop, as documented
    assert a.mpc_runner.pending is not None
    a.set_arm("light")  # with a solve in flight
    assert a.mpc_runner.pending is None and a.plan is None
    a.step(20)
    _assert_finite(a)
    assert a.plan is not None and a.desc.arm is not None
    assert a.plan.q.shape[1] == len(a.desc.arm.joints)


@pytest.mark.slow
def test_the_mpc_process_gives_the_thread_s_plans_to_the_bit():
    """The MPC in its own process is the thread's pipelined loop to the bit: the same
    states, the same plan (its end-effector path and torques from the parent's functions)
    through a reset, an arm switch with a solve in flight and a switch back; a child
    that dies leaves the loop solving in a thread, with the status saying so."""
    offset = np.array([0.1, 0.15, -0.15])
    runs = []
    for worker in ("thread", "process"):
        sim, ticks = _threaded_run(offset, worker)
        sim.reset()
        sim.step(30)
        sim.set_arm("light")
        sim.step(30)
        sim.set_arm("heavy")
        sim.set_target(sim.ee_w + offset)
        sim.step(40)
        runs.append((sim, ticks))
    (a, ticks_a), (b, ticks_b) = runs
    assert ticks_a == ticks_b
    np.testing.assert_array_equal(a.data.qpos, b.data.qpos)
    assert a.plan is not None and b.plan is not None
    np.testing.assert_array_equal(a.plan.q, b.plan.q)
    np.testing.assert_array_equal(a.plan.base_cmd, b.plan.base_cmd)
    np.testing.assert_array_equal(a.plan.ee_w, b.plan.ee_w)
    np.testing.assert_allclose(a.plan.tau, b.plan.tau, atol=0.0)
    assert np.all(np.isfinite(b.plan.ee_w)) and np.all(np.isfinite(b.plan.tau))
    proc = b.mpc_runner.proc
    assert proc is not None and proc._proc.poll() is None
    proc._proc.kill()
    proc._proc.wait()
    b.step(20)
    _assert_finite(b)
    assert b.mpc_worker == "thread" and b.mpc_runner.proc is None
    assert [kind for _, kind, _ in b.stats.events][-1] == "mpc_process_lost"
    assert b.plan is not None and b.stats.mpc_status == "ok"  # it solves on in a thread
    assert abs(b.time - b.plan.t0) < 3 * b.mpc_every * b.model.opt.timestep
    a.close()
    b.close()
    with pytest.raises(ValueError, match="mpc_worker must be one of"):
        AlmaSim("heavy", "flat", mpc_thread=True, mpc_worker="gpu")


@pytest.mark.slow
def test_a_silent_mpc_process_is_killed_and_the_loop_goes_on(monkeypatch):
    """A child that stops answering (here: stopped by SIGSTOP) is killed after
    ``ANSWER_TIMEOUT_S`` and the loop solves on in a thread."""
    import os
    import signal

    import lab.deploy.mpc_process as mpc_process

    sim = AlmaSim("heavy", "flat", mpc_thread=True, mpc_worker="process")
    sim.step(10)
    child = sim.mpc_runner.proc._proc  # type: ignore[union-attr]
    monkeypatch.setattr(mpc_process, "ANSWER_TIMEOUT_S", 0.5)
    os.kill(child.pid, signal.SIGSTOP)
    t0 = sim.time
    sim.step(20)  # returns: the loop did not wait on the stopped child
    assert sim.time == pytest.approx(t0 + 20 * sim.model.opt.timestep)
    child.wait(10.0)
    assert child.returncode is not None  # killed
    assert sim.mpc_worker == "thread" and [k for _, k, _ in sim.stats.events][-1] == (
        "mpc_process_lost"
    )
    _assert_finite(sim)
    assert sim.plan is not None


@pytest.mark.slow
def test_closing_the_sim_ends_the_mpc_process():
    """``close`` ends the child at once; a sim dropped without it ends it too."""
    sim = AlmaSim("heavy", "flat", mpc_thread=True, mpc_worker="process")
    sim.step(10)
    child = sim.mpc_runner.proc._proc  # type: ignore[union-attr]
    sim.close()
    assert child.poll() is not None
    sim = AlmaSim("heavy", "flat", mpc_thread=True, mpc_worker="process")
    sim.step(10)
    child = sim.mpc_runner.proc._proc  # type: ignore[union-attr]
    del sim
    import gc

    gc.collect()
    child.wait(10.0)
    assert child.returncode is not None


def test_the_draw_probe_rejects_a_threshold_that_is_not_a_triangle_count():
    from lab.app.browser import draw_probe

    assert "threshold: 1200," in draw_probe(1200)
    for bad in (0, -5):
        with pytest.raises(ValueError, match="positive triangle count"):
            draw_probe(bad)
