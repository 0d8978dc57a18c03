"""The MPC's online base-motion estimate (``lab.control.mpc.base_motion``): the rest pose
and the gait-locked ripple, forecast over the horizon."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lab.control.mpc.base_motion import BaseMotion

REST = np.array([0.52, 0.01, -0.04])  # p_z (m), roll, pitch (rad)
AMP = np.array([0.005, 0.012, 0.017])  # the trot's ripple seen on the shipped students
F_GAIT = 1.3  # Hz


def _pose(t: float) -> np.ndarray:
    """A base rocking at the gait's frequency and twice it, as a trot rocks it."""
    w = 2 * math.pi * F_GAIT
    return REST + AMP * np.array(
        [math.sin(2 * w * t), math.sin(w * t + 0.4), math.sin(2 * w * t + 1.0)]
    )


def _fed(seconds: float, dt: float = 0.01, gait: bool = True) -> BaseMotion:
    m = BaseMotion(tau_rest=0.5)
    for k in range(round(seconds / dt)):
        t = k * dt
        phase = (2 * math.pi * F_GAIT * t + 1.0) % (2 * math.pi) if gait else None
        m.update(t, _pose(t), phase)
    return m


def test_the_gait_ripple_is_forecast_over_the_horizon():
    """After 6 s of a steady trot the forecast of the next 0.8 s follows the rocking
    within 15 % of its amplitude, where holding the rest pose misses it by all of it."""
    dt, seconds = 0.01, 6.0
    m = _fed(seconds, dt)
    t0 = round(seconds / dt - 1) * dt
    s = np.linspace(0.0, 0.8, 17)
    truth = np.array([_pose(t0 + x) for x in s])
    err = np.abs(m.forecast(s) - truth).max(axis=0)
    assert np.all(err < 0.15 * AMP), (err, AMP)
    assert np.all(np.abs(truth - REST).max(axis=0) > 0.9 * AMP)
    np.testing.assert_allclose(m.omega, 2 * math.pi * F_GAIT, rtol=0.02)
    assert m.rest is not None
    np.testing.assert_allclose(m.rest, REST, atol=0.1 * AMP.max())


def test_without_a_gait_the_forecast_is_the_filtered_rest_pose():
    """No phase (the stance PD): no ripple, the rest pose is the low-pass filtered
    measurement (within the ripple's attenuated amplitude), the same at every node."""
    m = _fed(6.0, gait=False)
    f = m.forecast(np.linspace(0.0, 1.0, 21))
    assert np.ptp(f, axis=0).max() == 0.0
    np.testing.assert_allclose(f[0], REST, atol=0.3 * AMP.max())
    m.reset()
    assert m.rest is None and not m.table.any()


def test_bad_settings_say_what_is_allowed():
    with pytest.raises(ValueError, match=r"tau_rest must be > 0"):
        BaseMotion(tau_rest=0.0)
    with pytest.raises(ValueError, match=r"bins must be in \[4, 1024\]"):
        BaseMotion(bins=2)
