"""The announced push in the deployed loop (``lab.eval.deployed_push``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lab.eval.deployed_push import (
    MAX_DEVIATION_M,
    PUSH_FROM,
    DeployedPush,
    PushTrial,
    deployed_push,
)


def test_the_ladder_counts_up_to_the_first_force_not_withstood():
    trials = [(10.0, False, 0.02), (20.0, False, 0.05), (30.0, False, MAX_DEVIATION_M),
              (40.0, False, 0.01)]  # fmt: skip
    r = DeployedPush("side", [PushTrial(*t) for t in trials])
    assert r.withstood_n == 20.0  # 30 N moved the base 0.15 m: not withstood
    assert DeployedPush("side", [PushTrial(10.0, True, 0.0)]).withstood_n == 0.0
    for u in PUSH_FROM.values():
        assert math.isclose(math.hypot(*u), 1.0)
    assert PUSH_FROM["side"] == (0.0, 1.0) and PUSH_FROM["front"] == (-1.0, 0.0)


def test_bad_directions_and_ladders_say_what_is_allowed():
    with pytest.raises(ValueError, match=r"unknown push directions \['up'\]; valid: \['side'"):
        deployed_push("ours", ("up",))
    with pytest.raises(ValueError, match="0 < step_n <= max_n <= 1000"):
        deployed_push("ours", ("side",), step_n=0.0)


@pytest.mark.slow
def test_ours_withstands_a_light_announced_push_and_not_a_heavy_one_in_the_deployed_loop():
    """With the heavy arm and the MPC running, ``ours`` takes 50 N from the side without
    falling or moving 0.15 m, and the same ladder run twice gives the same trials; 600 N
    throws it over or off its place."""
    light = deployed_push("ours", ("side",), step_n=50.0, max_n=50.0)
    again = deployed_push("ours", ("side",), step_n=50.0, max_n=50.0)
    (t,) = light[0].trials
    assert t.withstood and light[0].withstood_n == 50.0, t
    assert again[0].trials == light[0].trials
    (heavy,) = deployed_push("ours", ("front_left",), step_n=600.0, max_n=600.0)
    (t,) = heavy.trials
    assert (t.fell or t.deviation_m >= MAX_DEVIATION_M) and heavy.withstood_n == 0.0, t
    assert np.isfinite(t.deviation_m)
