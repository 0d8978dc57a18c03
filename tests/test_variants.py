"""The shipped student variants in the app's loop: one loader, the decoded-wrench
deployment, recurrent state resets, and a few seconds of each variant walking."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from lab.deploy.sim import AlmaSim
from lab.learning.manifest import available_policies, default_policy

ENTRIES = available_policies()
STUDENTS = [n for n, e in ENTRIES.items() if not e.snapshot and e.is_student]


def test_the_default_policy_is_the_papers_student():
    assert default_policy() == "ours"
    assert ENTRIES["ours"].load().config["args"]["variant"] == "ours"
    assert ENTRIES["decoded"].wrench_input == "decoded"
    assert ENTRIES["decoded"].path == ENTRIES["ours"].path


PAPER_VARIANTS = ("ours", "current_prediction", "instantaneous", "no_wrench", "no_unobserved")


def test_all_six_variants_are_in_the_policy_panel_under_their_names():
    """The five trained variants (seed 0 under the variant's own name) and ``decoded``,
    each a student of that variant with a one-line description; the app lists them."""
    names = AlmaSim("heavy", "flat").policy_names()  # the Policy dropdown's options
    for v in PAPER_VARIANTS:
        e = ENTRIES[v]
        assert v in names and e.is_student and e.description, v
        shipped = e.load().config["shipped"]
        assert (shipped["variant"], int(shipped["seed"])) == (v, 0), (v, shipped)
    assert "decoded" in names and ENTRIES["decoded"].wrench_input == "decoded"
    # further seeds: "<variant>_s<seed>"; a student of another shipped teacher
    # "teacher_<x>": "<variant>_<x>" (seed 0) or "<variant>_<x>_s<seed>"
    teachers = {e.load().config["shipped"]["run"]: n for n, e in ENTRIES.items()
                if not e.is_student and not e.snapshot}  # fmt: skip
    for n, e in ENTRIES.items():
        if e.is_student and not e.snapshot and n not in (*PAPER_VARIANTS, "decoded"):
            cfg = e.load().config
            shipped, src = cfg["shipped"], Path(cfg["teacher"]).parent.name
            x = teachers.get(src, src).removeprefix("teacher")
            want = f"{shipped['variant']}{x}" + (f"_s{shipped['seed']}" if not x or
                                                int(shipped["seed"]) else "")  # fmt: skip
            assert n == want, (n, want, shipped, cfg["teacher"])


def test_the_decoded_deployment_ignores_the_mpc_prediction():
    """Deployed ``decoded``, the policy's action does not depend on the wrench
    prediction it is given (its own decoded wrench takes its place); deployed as
    ``ours``, the same checkpoint answers to it."""
    from lab.control.locomotion import LocomotionInputs

    actions = {}
    for name in ("ours", "decoded"):
        for f in (0.0, 150.0):
            sim = AlmaSim("heavy", "flat", policy=name)
            sim.step(40)
            pred = np.zeros((5, 6))
            pred[:, 1] = f
            actions[name, f] = [sim.loco.step(sim.data, LocomotionInputs(np.zeros(3), pred))
                                for _ in range(3)]  # fmt: skip
    np.testing.assert_allclose(actions["decoded", 0.0], actions["decoded", 150.0], atol=1e-6)
    assert np.abs(np.array(actions["ours", 0.0]) - actions["ours", 150.0]).max() > 1e-2


def test_the_controller_computes_only_the_groups_its_policy_reads():
    """A student's controller builds its three groups and skips the teacher's
    (``privileged``, the clean scan and wrench); each group equals the one computed with
    every group of the configuration, as for a policy that does not name its groups."""
    from lab.control.locomotion import LocomotionInputs

    sim = AlmaSim("heavy", "rough", policy="ours")
    sim.step(40)
    pred = np.random.default_rng(0).normal(0.0, 30.0, (5, 6))
    inp = LocomotionInputs(np.array([0.3, -0.1, 0.2]), pred)
    loco = sim.loco
    assert loco.read_groups() == ["proprio", "height_scan_noisy", "wrench_noisy"]
    mine = loco.observations(sim.data, inp)
    assert sorted(mine.keys()) == sorted(loco.read_groups())
    policy, loco.policy = loco.policy, lambda obs: torch.zeros(1, 16)
    everything = loco.observations(sim.data, inp)
    loco.policy = policy
    assert {"privileged", "height_scan", "wrench"} <= set(everything.keys())
    for g in mine.keys():
        torch.testing.assert_close(mine[g], everything[g], atol=0.0, rtol=0.0)


def test_recurrent_state_restarts_on_reset_policy_and_arm_switch():
    sim = AlmaSim("heavy", "flat", policy="ours")

    def fresh() -> bool:
        pol = sim.policy
        assert pol is not None and pol.scripted is not None
        return pol.scripted.h is None and sim.wrench_decoded_b is None

    assert fresh()
    sim.step(8)
    assert not fresh()
    sim.set_arm("light")
    assert fresh()
    sim.step(8)
    sim.reset()
    assert fresh()
    sim.step(8)
    sim.set_policy("decoded")
    assert fresh()
    sim.step(8)
    assert sim.wrench_decoded_b is not None and np.all(np.isfinite(sim.wrench_decoded_b))


@pytest.mark.slow
@pytest.mark.parametrize("name", STUDENTS)
def test_each_student_variant_walks_the_heavy_arm_to_moving_targets(name):
    """4 s in the app's loop, heavy arm, the target moved every second (the base has to
    step): no NaN, no fall, and the decoder's vertical force against the measured arm
    mount force (means over the last 2 s; the heavy arm weighs on the base with ~100 N):
    50-150 % for a variant given the wrench stream, 35-150 % for ``no_wrench``, whose
    decoder infers the load from proprioception alone (measured at 600 iterations: 58-95 %
    and 46-53 %)."""
    torch.manual_seed(0)
    sim = AlmaSim("heavy", "flat", policy=name)
    ee0 = sim.ee_w
    dec, meas = [], []
    for k in range(200):
        if k % 50 == 0:
            sim.set_target(ee0 + np.array([0.25 * (k // 50), 0.1 * (-1) ** (k // 50), 0.0]))
        sim.step(4)
        assert np.all(np.isfinite(sim.data.qpos)) and np.all(np.isfinite(sim.command))
        if k >= 100 and sim.wrench_decoded_b is not None:
            dec.append(sim.wrench_decoded_b[2])
            meas.append(sim.wrench_meas_b[2])
    assert not sim.diverged and sim.falls == [], sim.falls
    assert len(dec) == 100
    assert np.mean(meas) < -80.0
    low = 0.35 if ENTRIES[name].load().config["args"]["variant"] == "no_wrench" else 0.5
    assert low < np.mean(dec) / np.mean(meas) < 1.5, (np.mean(dec), np.mean(meas))
