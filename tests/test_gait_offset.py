"""The phase-locked offset-free correction of the end-effector target
(``lab.control.mpc.gait_offset``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lab.control.mpc.gait_offset import GaitOffset

OMEGA = 2 * math.pi * 1.45  # rad/s, the shipped students' trot


def _residual(phi: float | np.ndarray) -> np.ndarray:
    """A gait-locked end-effector error (M, 3), m: a steady part and two harmonics."""
    phi = np.atleast_1d(phi)
    return np.stack(
        [0.002 + 0.004 * np.sin(phi), 0.003 * np.cos(2 * phi), 0.006 * np.sin(2 * phi + 0.5)], 1
    )


def test_the_learned_offset_cancels_a_gait_locked_error():
    """A plant that puts the end-effector where the plan aims, plus the gait's residual:
    after 10 s at 100 Hz (gain 0.1) the error left is under 15 % of the residual at every
    phase, the table holds the residual, and a 10-cm error (a target that just jumped)
    leaves it unchanged."""
    g = GaitOffset(gain=0.1)
    dt = 0.01
    for k in range(1000):
        phi = (OMEGA * k * dt) % (2 * math.pi)
        e = _residual(phi)[0] - g.ahead(np.array([phi]))[0]
        g.learn(phi, e)
    phis = np.linspace(0.0, 2 * math.pi, 64, endpoint=False)
    left = _residual(phis) - g.ahead(phis)
    assert np.abs(left).max() < 0.15 * np.abs(_residual(phis)).max(), np.abs(left).max()
    before = g.table.copy()
    assert not g.learn(1.0, np.array([0.1, 0.0, 0.0]))
    assert not g.learn(math.nan, np.zeros(3)) and not g.learn(1.0, np.full(3, np.nan))
    np.testing.assert_array_equal(g.table, before)


def test_the_offset_is_clipped_and_turned_into_the_world_frame():
    g = GaitOffset(gain=1.0, limit_m=0.01)
    for _ in range(50):
        g.learn(0.3, np.array([0.02, 0.0, -0.02]))  # each below learn_below_m (0.03)
    assert np.abs(g.table).max() <= 0.01 + 1e-12
    c = g.ahead(np.array([0.3]))[0]
    w = g.offset_w(np.array([0.3]), math.pi / 2)[0]  # heading x is world y
    np.testing.assert_allclose(w, [-c[1], c[0], c[2]], atol=1e-12)
    g.reset()
    assert not g.table.any() and g.updates == 0


def test_bad_settings_say_what_is_allowed():
    with pytest.raises(ValueError, match=r"gain must be in \(0, 1\]"):
        GaitOffset(gain=0.0)
    with pytest.raises(ValueError, match=r"bins must be in \[4, 1024\]"):
        GaitOffset(bins=3)
    with pytest.raises(ValueError, match=r"limit_m must be in \(0, 0.5\] m"):
        GaitOffset(limit_m=1.0)
