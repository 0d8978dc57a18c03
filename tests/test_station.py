"""The standoff a walking base heads for (``lab.control.mpc.station``), alone and in the
MPC's plan."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from lab.control.mpc import ArmMpc
from lab.control.mpc.station import STANDOFF_MARGIN_M, comfortable, standoff, within_reach
from lab.robot import build_alma
from lab.robot.spatial import rpy_to_matrix

LEVEL = np.array([0.0, 0.0, 0.5, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def mpc():
    return ArmMpc(build_alma("heavy"))


def _seen_from(goal: np.ndarray, base: np.ndarray, p: np.ndarray) -> np.ndarray:
    pose = np.array([goal[0], goal[1], *base[2:5], goal[2]])
    return rpy_to_matrix(pose[3:6]).T @ (p - pose[0:3])


def test_a_far_target_draws_the_base_onto_the_line_to_it_with_room_to_reach(mpc):
    ws = mpc.workspace
    mid = 0.5 * (ws.r_min + ws.r_max)
    for p in (np.array([2.0, 0.0, 0.8]), np.array([-1.2, 1.6, 0.6]), np.array([0.3, -2.5, 1.1])):
        g = standoff(ws, LEVEL, p)
        assert g is not None and g[2] == LEVEL[5]  # the heading is kept
        u = (p[0:2] - LEVEL[0:2]) / np.linalg.norm(p[0:2] - LEVEL[0:2])
        along = g[0:2] - LEVEL[0:2]
        assert abs(along[0] * u[1] - along[1] * u[0]) < 1e-9  # on the line
        assert 0.0 < along @ u < np.linalg.norm(p[0:2])  # towards the target, short of it
        p_b = _seen_from(g, LEVEL, p)
        r = comfortable(ws, p_b)
        assert r is not None and abs(r - mid) < 0.1, (p, r, mid)
        assert within_reach(ws, np.array([g[0], g[1], *LEVEL[2:5], g[2]]), p)


def test_the_standoff_is_the_best_distance_of_the_one_by_one_search(mpc):
    """``standoff`` tries every distance at once; it picks what trying each ``D`` in turn
    with ``comfortable`` (first best kept) picks, bit for bit, or None with it."""
    ws = mpc.workspace
    mid = 0.5 * (ws.r_min + ws.r_max)
    rng = np.random.default_rng(3)
    nones = 0
    for i in range(300):
        b = np.r_[rng.uniform(-2, 2, 2), rng.uniform(0.4, 0.6), rng.uniform(-0.2, 0.2, 2),
                  rng.uniform(-3, 3)]  # fmt: skip
        p = np.r_[b[0:2] + rng.uniform(-0.3, 0.3, 2) * (1 if i % 5 else 10), rng.uniform(0.2, 1.3)]
        u = (p[0:2] - b[0:2]) / math.hypot(*(p[0:2] - b[0:2]))
        best, gap = None, np.inf
        for D in np.arange(0.3, 1.0 + 1e-9, 0.01):
            g = p[0:2] - D * u
            r = comfortable(ws, _seen_from(np.array([g[0], g[1], b[5]]), b, p))
            if r is not None and abs(r - mid) < gap:
                best, gap = g, abs(r - mid)
        got = standoff(ws, b, p)
        if best is None:
            assert got is None
            nones += 1
        else:
            assert got is not None
            np.testing.assert_array_equal(got, [best[0], best[1], b[5]])
    assert 0 < nones < 150  # both kinds of case were tried


def test_a_target_over_the_trunk_sends_the_base_back(mpc):
    ws = mpc.workspace
    p = np.array([0.22, 0.0, 0.56])  # 6 cm above the base's origin: in the trunk box
    assert comfortable(ws, p - LEVEL[0:3]) is None
    g = standoff(ws, LEVEL, p)
    assert g is not None and g[0] < -0.2  # back along the heading
    p_b = _seen_from(g, LEVEL, p)
    assert np.all(p_b - STANDOFF_MARGIN_M < ws.box_lo) or np.any(
        p_b > ws.box_hi + STANDOFF_MARGIN_M
    )


def test_the_walking_plan_heads_for_the_standoff_and_a_settled_base_is_held(mpc):
    mpc.reset()
    q, qd = np.array(mpc.desc.arm.rest_q), np.zeros(mpc.n)
    far = np.array([2.0, 0.5, 0.8])
    res = None
    for k in range(60):  # 0.6 s: past the ramp to the top speed (0.8 m/s^2)
        res = mpc.step(LEVEL, q, qd, far, 0.01 * k, base_twist=np.zeros(3))
    assert res is not None and res.standoff is not None and res.anchor is None
    goal = res.standoff[0:2]
    c = res.base_cmd  # heading frame = world here (yaw 0)
    assert np.linalg.norm(c[0:2]) > 0.9 * mpc.config.v_max
    assert math.cos(math.atan2(c[1], c[0]) - math.atan2(goal[1], goal[0])) > 0.98
    # Within reach, standing still: held at an anchor, no standoff.
    mpc.reset()
    near = np.asarray(mpc.ee_world(LEVEL, q)).ravel() + np.array([0.05, 0.0, 0.0])
    for k in range(30):
        res = mpc.step(LEVEL, q, qd, near, 0.01 * k, base_twist=np.zeros(3), command=np.zeros(3))
    assert res.anchor is not None and res.standoff is None


def test_a_held_base_tracks_with_the_standing_weights(mpc):
    """The plan's running end-effector and joint-speed weights are the walking base's
    while it walks to a far target and the standing base's once it is held at an anchor,
    and a held plan then runs nearer its target."""
    W, L = mpc.config.weights, mpc.layout
    assert W.ee_station > W.ee and W.omega_station < W.omega
    q, qd = np.array(mpc.desc.arm.rest_q), np.zeros(mpc.n)
    mpc.reset()
    for k in range(20):
        res = mpc.step(LEVEL, q, qd, np.array([2.0, 0.5, 0.8]), 0.01 * k, base_twist=np.zeros(3))
    assert res.anchor is None
    np.testing.assert_array_equal(mpc._pvec[L.track], [W.ee, W.omega])
    near = np.asarray(mpc.ee_world(LEVEL, q)).ravel() + np.array([0.1, 0.0, 0.05])
    ends = {}
    for weights in (W, dataclasses.replace(W, ee_station=W.ee, omega_station=W.omega)):
        m = ArmMpc(mpc.desc, dataclasses.replace(mpc.config, weights=weights))
        for k in range(30):
            res = m.step(LEVEL, q, qd, near, 0.01 * k, base_twist=np.zeros(3),
                         command=np.zeros(3))  # fmt: skip
        assert res.anchor is not None
        np.testing.assert_array_equal(m._pvec[L.track], [weights.ee_station, weights.omega_station])
        ends[weights.ee_station] = float(np.linalg.norm(res.ee_w[4] - near))  # 0.2 s ahead
    assert ends[W.ee_station] < 0.6 * ends[W.ee], ends  # measured 7.7 against 16.0 mm


def test_only_the_standoff_walks_the_base_back_from_a_target_over_the_trunk():
    """The MPC's own clamp lifts such a target out of the trunk box, where the arm reaches
    the lifted point: without the standoff nothing walks the base, with it the base backs
    off until the target itself is in reach."""
    from lab.control.mpc import MpcConfig

    p = np.array([0.3, 0.0, 0.58])
    commands = {}
    for on in (False, True):
        m = ArmMpc(build_alma("heavy"), MpcConfig(standoff=on))
        assert m.desc.arm is not None
        q, qd = np.array(m.desc.arm.rest_q), np.zeros(m.n)
        for k in range(40):
            res = m.step(LEVEL, q, qd, p, 0.01 * k, base_twist=np.zeros(3))
        commands[on] = res.base_cmd
    assert abs(commands[False][0]) < 0.05, commands  # within a walking policy's dead band
    assert commands[True][0] < -0.1 and commands[True][0] < 3.0 * commands[False][0], commands


def test_plans_that_stay_short_release_the_anchor_until_one_reaches_again(mpc):
    """A settled base with the target in reach is anchored. Plans that stop more than
    ``anchor_short_m`` short keep it for ``SHORT_GRACE_S``, then release it, and no anchor
    is set again while they stay short, though the command is zero (before, the anchor
    was set again on the next tick, and a torque-bound arm stayed 9-36 cm short for whole
    5-s holds). The first plan that reaches lets it be set again."""
    from lab.control.mpc.station import SHORT_GRACE_S, StationKeeping

    st = StationKeeping(mpc.workspace, settle_command=0.05, short_m=0.02)
    p = LEVEL[0:3] + mpc.workspace.shoulder_b + np.array([0.5, 0.0, 0.0])
    assert within_reach(mpc.workspace, LEVEL, p)
    zero = np.zeros(3)
    assert st.update(LEVEL, p, zero, 0.0, True, 0.0) is not None
    held = [st.update(LEVEL, p, zero, 0.09, True, 0.01 * k) is not None for k in range(1, 100)]
    first_free = held.index(False) + 1
    assert math.isclose(0.01 * first_free - 0.01, SHORT_GRACE_S, abs_tol=0.011), first_free
    assert not any(held[first_free - 1 :])  # not set again while the plans stay short
    assert st.update(LEVEL, p, zero, 0.005, True, 1.0) is not None  # a plan that reaches
    assert st.update(LEVEL, None, zero, 0.0, True, 1.01) is None  # clamped: not in reach
