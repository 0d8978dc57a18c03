"""Shipping a run into policies/ and loading it back for inference."""

from __future__ import annotations

import json

import pytest
import torch

from lab.learning.manifest import available_policies
from lab.learning.policy import PolicyLoadError, load_policy
from lab.learning.ship import ship
from tests.test_app import make_tiny_policy


def test_ship_then_load_gives_the_same_actions(tmp_path):
    run = make_tiny_policy(tmp_path, run="tiny")
    before = load_policy(run)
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
    assert "tiny (training snapshot)" in entries


def test_ship_and_load_reject_bad_input(tmp_path):
    with pytest.raises(ValueError, match="is 'nope' a training run"):
        ship("nope", "x", "", root=tmp_path)
    make_tiny_policy(tmp_path, run="tiny")
    with pytest.raises(ValueError, match="invalid policy name"):
        ship("tiny", "a/b", "", root=tmp_path)
    with pytest.raises(PolicyLoadError, match=r"no policy\.pt or latest\.pt"):
        load_policy(tmp_path)
