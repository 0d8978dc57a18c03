"""The end-effector tracking evaluation (``lab.eval.tracking``) and the loop pieces it
measures: the target's preview and the error split."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from lab.deploy.sim import AlmaSim
from lab.deploy.target import PREVIEW_TAU_S, TARGET_STILL_S
from lab.eval.tracking import run_tracking


@pytest.fixture(scope="module")
def sim() -> AlmaSim:
    return AlmaSim(arm="heavy", scene="flat")


def test_a_dragged_target_is_previewed_at_its_velocity(sim):
    """A target moved at 0.3 m/s by one call per MPC tick is carried on at that velocity,
    damped: p + v tau (1 - exp(-s / tau)); a jump, or a target left alone, is a point."""
    sim.reset()
    p0, v = sim.target_w.copy(), np.array([0.0, 0.3, 0.0])
    for k in range(60):
        sim.set_target(p0 + v * (0.01 * k))
        sim.step(2)
    prev = sim.target_preview()
    s = sim.stack.mpc.t_grid[:, None]
    expect = sim.target_w + v * PREVIEW_TAU_S * (1.0 - np.exp(-s / PREVIEW_TAU_S))
    np.testing.assert_allclose(prev, expect, atol=2e-3)
    np.testing.assert_allclose(sim.target_vel_w, v, atol=1e-2)
    sim.set_target(sim.target_w + np.array([0.0, -0.3, 0.0]))  # a jump: set, not dragged
    assert sim.target_preview().shape == (3,)
    sim.step(round(TARGET_STILL_S / sim.model.opt.timestep) + 2)
    assert sim.target_preview().shape == (3,)


@pytest.mark.slow
def test_tracking_steps_on_the_stance_split_the_error_by_cause():
    """The stance PD (no policy) after each of the six steps within reach: the end-effector
    is within 1 cm to stay after less than 1.5 s and ends within 5 mm (the stance's added
    leg damping keeps the loaded base from rocking); the split's four terms bound the
    total error (their vector sum is it, so their mean norms add up to at least its
    mean)."""
    res = run_tracking(None, "heavy", ("steps",))
    final, settle = res.steps["final_m"], res.steps["settle_1cm_s"]
    assert len(final) == 6 and max(final) < 0.005, final
    assert max(settle) < 1.5, settle
    s = res.split
    parts = s["split_preview_m"] + s["split_plan_m"] + s["split_base_m"] + s["split_execution_m"]
    assert s["split_total_m"] <= parts + 1e-9
    assert 0.0 < s["split_total_m"] < 0.1
    assert res.falls == 0 and res.mpc_fallbacks == 0


@pytest.mark.slow
def test_the_trotting_student_holds_still_targets_within_a_centimetre():
    """``ours`` after each of the six steps within reach: it ends within 1 cm of every
    target and is within 1 cm to stay after at most 1.5 s on every step (measured
    0.33-1.15 s; the trot's rocking is made up for by the sway in the base model, the
    standing base's tracking weights, the base feedback and the learned gait offset; with
    the walking base's weights the step back and up took 2.56 s)."""
    from lab.learning.manifest import available_policies

    res = run_tracking(available_policies()["ours"].load(), "heavy", ("steps",))
    final, settle = res.steps["final_m"], res.steps["settle_1cm_s"]
    assert max(final) < 0.01, final
    assert max(settle) <= 1.5, settle
    assert res.falls == 0


@pytest.mark.slow
def test_the_cli_rejects_an_unknown_policy_and_a_bad_mpc_value():
    def cli(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "lab.eval.tracking", *args],
                              capture_output=True, text=True, timeout=120)  # fmt: skip

    r = cli("--policy", "nope", "--references", "steps")
    assert r.returncode != 0 and "not a policy name" in r.stderr and "'stand'" in r.stderr
    r = cli("--policy", "stand", "--mpc.torque-margin", "1.5")
    assert r.returncode != 0 and "torque_margin must be in (0, 1]" in r.stderr
