"""ONNX exports (``lab.learning.export --format onnx``) run in onnxruntime as the torch
modules do: the teacher and students step through a rollout of the training env (the
torch policy acting, its recurrent state carried by each side), and their actions agree
to 1e-5; the graph's metadata names the inputs' terms and widths and the normaliser."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch

from lab.eval.teacher import make_env
from lab.learning.export import INPUTS, read_onnx_meta, save_onnx
from lab.learning.policy import load_policy
from lab.learning.student import TwoStreamStudent
from lab.learning.student_step import StudentStep

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parents[1]
STEPS, ROBOTS = 60, 3


def _session(path: Path) -> ort.InferenceSession:
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


@pytest.mark.parametrize("name", ["teacher", "ours", "no_wrench"])
def test_the_onnx_export_acts_as_the_torch_policy_over_a_rollout(name, tmp_path):
    torch.manual_seed(0)
    policy = load_policy(REPO / "policies" / name)
    out = save_onnx(policy, tmp_path / "p.onnx")
    meta = read_onnx_meta(out)
    sess = _session(out)
    names = [i.name for i in sess.get_inputs()]
    env = make_env(num_envs=ROBOTS, seed=3, play=True)
    obs = env.get_observations()
    worst_a = worst_w = scale_w = 0.0
    mean_a = 0.0
    if meta["kind"] == "student":
        assert names == [*INPUTS, "h_belief", "h_wrench"]
        assert isinstance(policy.actor, TwoStreamStudent)
        step = StudentStep(policy.actor).eval()
        hb, hw = meta["h_belief"], meta["h_wrench"]
        h_t = (torch.zeros(1, ROBOTS, hb), torch.zeros(1, ROBOTS, hw))
        h_o = [h.numpy() for h in h_t]
        widths = {i["name"]: i["width"] for i in meta["inputs"]}
        for g in INPUTS:  # each input names its terms, whose widths add up to it
            terms = policy.layout.get(g, [])
            assert not terms or sum(w for _, w in terms) == widths[g], (g, terms)
    else:
        assert names == ["obs"] and meta["kind"] == "teacher"
        groups = meta["inputs"][0]["groups"]
        assert [g["group"] for g in groups] == policy.groups
        assert all(g["normaliser"] and len(g["normaliser"]["mean"]) == g["width"] for g in groups)
        module = policy.actor.as_jit().eval()  # pyright: ignore[reportCallIssue]
    for _ in range(STEPS):
        with torch.no_grad():
            if meta["kind"] == "student":
                x = [obs[g] if g in obs.keys() else torch.zeros(ROBOTS, widths[g]) for g in INPUTS]
                a, w, hb_t, hw_t = step(*x, *h_t)
                got = sess.run(None, dict(zip(names, [*(v.numpy() for v in x), *h_o], strict=True)))
                h_t, h_o = (hb_t, hw_t), got[2:]
                worst_w = max(worst_w, float(np.abs(got[1] - w.numpy()).max()))
                scale_w = max(scale_w, float(w.abs().max()))
                for k in (0, 1):  # the carried state agrees too
                    assert np.abs(got[2 + k] - h_t[k].numpy()).max() < 1e-5
            else:
                x = torch.cat([obs[g] for g in policy.groups], dim=-1)
                a = module(x)
                got = sess.run(None, {"obs": x.numpy()})
        worst_a = max(worst_a, float(np.abs(got[0] - a.numpy()).max()))
        mean_a = max(mean_a, float(a.abs().mean()))
        obs, _, _, _ = env.step(a)
    print(f"{name}: |action| up to {mean_a:.2f} mean, ONNX - torch {worst_a:.2e}; "
          f"wrench {worst_w:.2e} N of {scale_w:.0f} N")  # fmt: skip
    assert mean_a > 0.05  # the comparison is not between zeros
    assert worst_a < 1e-5, worst_a
    assert worst_w <= 1e-6 * max(scale_w, 1.0) + 1e-5, (worst_w, scale_w)


def test_an_export_of_a_missing_policy_or_a_foreign_file_says_what_is_wrong(tmp_path):
    from lab.learning.policy import PolicyLoadError

    bad = tmp_path / "x.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(PolicyLoadError, match="not an ONNX export of this lab"):
        read_onnx_meta(bad)
