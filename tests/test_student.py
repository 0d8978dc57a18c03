"""Two-stream student (paper Fig. 7b) and its DAgger distillation (eq. 9-10)."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from lab.learning.policy import load_policy
from lab.learning.student import VARIANTS, TwoStreamStudent, student_groups, student_train_cfg

TEACHER = load_policy("policies/teacher")
WIDTHS = {g: sum(w for _, w in t) for g, t in TEACHER.layout.items()}


def _obs(n: int = 4, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {k: torch.randn(n, w, generator=g) for k, w in WIDTHS.items()}, batch_size=[n]
    )


def _student(variant: str) -> TwoStreamStudent:
    torch.manual_seed(0)
    cfg = student_train_cfg(variant, TEACHER.config["runner"])
    s = dict(cfg["student"])
    s.pop("class_name")
    return TwoStreamStudent(_obs(), cfg["obs_groups"], "student", 16, **s)


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_variant_steps_with_finite_outputs(variant):
    m = _student(variant)
    obs = _obs()
    a = m(obs)
    assert a.shape == (4, 16) and torch.isfinite(a).all()
    extras = m.last
    assert extras["e_scan"].shape == (4, 24) and extras["e_w"].shape == (4, 16)
    n_dec = WIDTHS["privileged"] + WIDTHS["height_scan"] + WIDTHS["decoder_targets"]
    assert extras["decoded"].shape == (4, n_dec)
    assert ("wrench_noisy" in m.obs_groups) == (variant != "no_wrench")


def test_the_streams_are_recurrent_and_reset_per_robot():
    m = _student("ours")
    obs = _obs()
    first = m(obs)
    second = m(obs)  # same input, new hidden state: a recurrent model answers differently
    assert not torch.allclose(first, second)
    m.reset(torch.tensor([1, 0, 0, 0]))
    third = m(obs)
    torch.testing.assert_close(third[0], first[0])  # robot 0 restarted
    assert not torch.allclose(third[1], first[1])
    m.reset()
    torch.testing.assert_close(m(obs), first)


def test_the_decoder_reads_only_the_belief_stream():
    """Changing the wrench observation changes the actions but not what the decoder
    estimates (the external wrench is decoded from proprioception and the scan alone)."""
    m = _student("ours")
    obs = _obs()
    a0, dec0 = m(obs), m.last["decoded"]
    m.reset()
    other = obs.clone()
    other["wrench_noisy"] = other["wrench_noisy"] + 3.0
    a1, dec1 = m(other), m.last["decoded"]
    torch.testing.assert_close(dec0, dec1)
    assert not torch.allclose(a0, a1)


def test_instantaneous_sees_only_the_current_wrench():
    m = _student("instantaneous")
    obs = _obs()
    a0 = m(obs)
    m.reset()
    other = obs.clone()
    other["wrench_noisy"][:, 6:30] += 5.0  # horizons 0.2-0.8 s
    torch.testing.assert_close(m(other), a0)
    m.reset()
    other["wrench_noisy"][:, 0:6] += 5.0  # horizon 0
    assert not torch.allclose(m(other), a0)


def test_current_prediction_keeps_no_wrench_history():
    m = _student("current_prediction")
    assert not any(isinstance(x, torch.nn.GRU) for x in m.wrench.modules())  # type: ignore[union-attr]


def test_init_from_teacher_copies_the_head_and_proprio_statistics():
    from lab.learning.models import EncodedMLPModel

    m = _student("ours")
    teacher = TEACHER.actor
    assert isinstance(teacher, EncodedMLPModel)
    m.init_from_teacher(teacher)
    for a, b in zip(m.mlp.parameters(), teacher.mlp.parameters(), strict=True):
        torch.testing.assert_close(a, b)
    p = WIDTHS["proprio"]
    mean_s = m.norms["proprio"].state_dict()["_mean"]
    mean_t = teacher.obs_normalizer.state_dict()["_mean"]
    torch.testing.assert_close(mean_s, mean_t[:, :p])


def test_bad_variant_is_rejected():
    with pytest.raises(ValueError, match="unknown student variant 'big'"):
        student_groups("big")


@pytest.mark.slow
def test_distillation_reduces_the_losses(tmp_path):
    """20 DAgger iterations of the ``ours`` student from the shipped teacher (16 robots on
    a plane): the action, embedding and decoder losses all fall, the checkpoint resumes,
    and the recorded config loads back as a policy that acts."""
    from lab.train import StudentArgs, train_student

    args = StudentArgs(
        run_name="s", num_envs=16, iterations=20, terrain="plane", save_interval=10,
        policies_dir=tmp_path / "p", log_dir=tmp_path / "l",
    )  # fmt: skip
    train_student(args)
    log = (tmp_path / "l" / "s" / "train.log").read_text()

    def losses(name: str) -> list[float]:
        return [float(line.split(":")[-1]) for line in log.splitlines()
                if line.strip().startswith(f"Mean {name} loss")]  # fmt: skip

    for name in ("action", "embedding", "decoder"):
        v = losses(name)
        assert len(v) == 20
        assert sum(v[-5:]) < 0.8 * sum(v[:5]), (name, v)
    args.iterations = 22
    train_student(args)
    with open(tmp_path / "p" / "s" / "progress.csv", newline="") as f:
        assert [int(r["iteration"]) for r in csv.DictReader(f)][-1] == 22
    pol = load_policy(tmp_path / "p" / "s")
    assert pol.groups == student_groups("ours")
    a = pol(_obs(1))
    assert a.shape == (1, 16) and torch.isfinite(a).all()
    # the occlusion statistics come from the student's own per-group normaliser
    stats = pol.group_stats("wrench_noisy")
    assert stats is not None
    mean, std = stats
    assert isinstance(pol.actor, TwoStreamStudent)
    norm_mean = pol.actor.norms["wrench_noisy"]._mean
    assert isinstance(norm_mean, torch.Tensor)
    torch.testing.assert_close(mean, norm_mean[0])
    assert mean.shape == (WIDTHS["wrench_noisy"],) and torch.all(std > 0)
    assert pol.group_stats("wrench") is None  # the teacher's group: not the student's
    # the student drives the app's loop under its recorded config: a moving target, no NaN
    from lab.deploy.sim import AlmaSim

    sim = AlmaSim(arm="heavy", scene="flat")
    sim.use_policy(pol, "student")
    sim.set_occlusion(np.array([False, True, False, False, True]))
    for k in range(4):
        sim.set_target(sim.ee_w + np.array([0.05 * (-1) ** k, 0.05, 0.0]))
        sim.step(40)
    assert not sim.diverged and np.all(np.isfinite(sim.command))
    assert np.all(np.isfinite(sim.data.qpos))


@pytest.mark.slow
def test_the_student_benchmark_splits_an_iteration_into_its_parts():
    import re
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "lab.bench.student", "--num-envs", "4", "--steps-per-env", "4",
         "--iterations", "1", "--inference-calls", "5"],
        capture_output=True, text=True, timeout=600, check=True,
    ).stdout  # fmt: skip
    shares = {
        m.group(1).strip(): float(m.group(3))
        for m in re.finditer(r"^  (.+?)\s+(-?[\d.]+) s\s+(-?[\d.]+) %$", out, re.M)
    }
    assert set(shares) == {"env", "teacher labels", "student acting", "update (TBPTT)", "other"}
    assert sum(shares.values()) == pytest.approx(100.0, abs=0.5)
    assert all(v > 0 for k, v in shares.items() if k != "other"), shares
    assert re.search(
        r"inference, one robot, deployed \(frozen TorchScript\): median [\d.]+ ms", out
    )


def _loaded(m: TwoStreamStudent):
    from pathlib import Path

    from lab.learning.policy import LoadedPolicy

    return LoadedPolicy(m.eval(), list(m.obs_groups), TEACHER.layout, {}, Path("untrained.pt"))


@pytest.mark.parametrize("variant", VARIANTS)
def test_the_torchscript_export_matches_the_training_module(variant, tmp_path, monkeypatch):
    """The saved export, compiled without the (deprecated) tracer and loaded with torch
    alone, steps 30 times on 3 robots (robot 1's state zeroed at step 15) with the
    training module's actions and decoded wrench."""
    from lab.learning.export import load_export, save_export

    def no_trace(*args, **kwargs):
        raise AssertionError("the TorchScript export must not trace")

    monkeypatch.setattr(torch.jit, "trace", no_trace)
    m = _student(variant)
    for p in m.parameters():  # not the init's small numbers: differences must show
        p.data.add_(0.05 * torch.randn_like(p))
    save_export(_loaded(m), tmp_path / "s.ts")
    ts = torch.jit.load(str(tmp_path / "s.ts"))  # plain torch
    _, meta = load_export(tmp_path / "s.ts")
    assert meta["variant"] == variant and meta["h_belief"] == 128
    h_b, h_w = torch.zeros(1, 3, meta["h_belief"]), torch.zeros(1, 3, meta["h_wrench"])
    m.reset()
    worst_a = worst_w = 0.0
    for t in range(30):
        obs = _obs(3, seed=t)
        if t == 15:
            m.reset(torch.tensor([0, 1, 0]))
            h_b, h_w = h_b.clone(), h_w.clone()
            h_b[:, 1], h_w[:, 1] = 0.0, 0.0
        with torch.no_grad():
            out, extras = m.core(obs)
            a, w, h_b, h_w = ts(obs["proprio"], obs["height_scan_noisy"], obs["wrench_noisy"],
                                h_b, h_w)  # fmt: skip
        worst_a = max(worst_a, float((a - out).abs().max()))
        worst_w = max(worst_w, float((w - m.decoded_wrench(extras["decoded"])).abs().max()))
    assert worst_a < 1e-5 and worst_w < 1e-3, (worst_a, worst_w)
    assert float(out.abs().mean()) > 0.05  # the comparison is not between zeros


def test_loaded_students_act_through_the_frozen_export():
    """``load_policy`` gives a student a frozen TorchScript step; it acts as the training
    module does, batch and per-robot resets included."""
    from lab.learning.policy import ScriptedStudent, load_policy

    pol = load_policy("policies/ours")
    assert isinstance(pol.scripted, ScriptedStudent) and pol.is_student
    assert isinstance(pol.actor, TwoStreamStudent)
    pol.reset()
    pol.actor.reset()  # the training module, the reference, keeps its own state
    for t in range(20):
        obs = _obs(4, seed=t)
        if t == 10:
            dones = torch.tensor([1, 0, 0, 1])
            pol.reset(dones)
            pol.actor.reset(dones)
        a = pol(obs)
        with torch.no_grad():
            ref = pol.actor(obs)
        torch.testing.assert_close(a, ref, atol=1e-4, rtol=1e-4)
    w = pol.decoded_wrench()
    assert w is not None and w.shape == (4, 6) and torch.isfinite(w).all()
    assert not TEACHER.is_student and TEACHER.decoded_wrench() is None


def test_the_decoder_target_and_its_read_out_are_the_env_wrench_in_newtons():
    """A decoder output equal to its training target reads back as the env's external
    wrench on the base (N, Nm), and the distillation's wrench loss of it is 0."""
    from lab.envs.locomotion.config import make_env_config
    from lab.envs.locomotion.env import LocomotionEnv
    from lab.learning.distillation import StudentDistillation
    from lab.wrench import wrench_world_to_base

    cfg = make_env_config(num_envs=3, seed=1)
    cfg.terrain.mode = "plane"
    env = LocomotionEnv(cfg)
    for _ in range(40):
        obs, *_ = env.step(torch.zeros(3, 16))
    ext_b = wrench_world_to_base(env._state().R_wb, env.external_wrench_w)
    assert np.abs(ext_b[:, 0:3]).max() > 5.0  # a wrench is on (the generator's)
    m = _student("ours")
    n_priv, n_scan = WIDTHS["privileged"], WIDTHS["height_scan"]
    dec = torch.zeros(3, m.decoder_wrench_offset + obs["decoder_targets"].shape[-1])
    assert m.decoder_wrench_offset == n_priv + n_scan
    dec[:, m.decoder_wrench_offset :] = obs["decoder_targets"]
    np.testing.assert_allclose(m.decoded_wrench(dec).numpy(), ext_b, rtol=1e-5, atol=1e-3)
    alg = object.__new__(StudentDistillation)  # only _losses is used
    alg.__dict__.update(student=m, teacher=TEACHER.actor)
    tobs = obs.clone()
    dec[:, :n_priv] = alg._teacher_parts(tobs)["privileged"]
    dec[:, n_priv : n_priv + n_scan] = alg._teacher_parts(tobs)["height_scan"]
    extras = {"e_scan": torch.zeros(3, 24), "e_w": torch.zeros(3, 16),
              "e_priv": torch.zeros(3, 16), "decoded": dec}  # fmt: skip
    terms = alg._losses(tobs, torch.zeros(3, 16), extras, torch.zeros(3, 16))
    assert float(terms["decoder"]) < 1e-10
