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


SWAY = np.array([0.004, 0.006, 0.010])  # x, y (m), yaw (rad): a trot's sway


def _sway(t: float) -> np.ndarray:
    w = 2 * math.pi * F_GAIT
    return SWAY * np.array([math.sin(2 * w * t + 0.3), math.sin(w * t), math.sin(w * t + 1.2)])


def test_the_sway_still_to_come_is_forecast_in_the_world_frame():
    """A standing base turned by 0.7 rad, swaying in x, y and yaw at the gait's frequency:
    after 6 s the forecast of the sway still to come over 0.5 s, relative to now, is
    within 20 % of the sway's amplitude, where no forecast misses by up to twice it; over
    the next second the sway's velocity (heading frame) is within 20 % of its peak on
    average."""
    dt, seconds, yaw0 = 0.01, 6.0, 0.7
    c, s = math.cos(yaw0), math.sin(yaw0)

    def planar(t: float) -> np.ndarray:
        sw = _sway(t)
        return np.array([c * sw[0] - s * sw[1], s * sw[0] + c * sw[1], yaw0 + sw[2]])

    m = BaseMotion(tau_rest=0.5)
    rate_err = []
    for k in range(round((seconds + 1.0) / dt)):
        t = k * dt
        m.update(t, _pose(t), (2 * math.pi * F_GAIT * t + 1.0) % (2 * math.pi), planar(t))
        if k == round(seconds / dt):
            ahead = np.linspace(0.0, 0.5, 11)
            truth = np.array([planar(t + a) - planar(t) for a in ahead])
            err = np.abs(m.sway_ahead(ahead) - truth).max(axis=0)
            assert np.all(err < 0.2 * SWAY), (err, SWAY)
            assert np.abs(truth).max(axis=0)[1] > 1.5 * SWAY[1]
        if k > round(seconds / dt):
            h = 1e-4  # the truth's velocity by central differences
            rate_err.append(np.abs(m.sway_rate() - (_sway(t + h) - _sway(t - h)) / (2 * h)))
    peak = 2 * math.pi * F_GAIT * SWAY * np.array([2.0, 1.0, 1.0])
    assert np.all(np.mean(rate_err, axis=0) < 0.2 * peak), (np.mean(rate_err, axis=0), peak)


def test_without_the_planar_pose_the_sway_restarts_and_without_a_gait_it_is_zero():
    m = BaseMotion(tau_rest=0.5)
    for k in range(400):
        t = k * 0.01
        m.update(t, _pose(t), (2 * math.pi * F_GAIT * t) % (2 * math.pi), np.r_[_sway(t)])
    assert np.abs(m.sway_ahead(np.array([0.2]))).max() > 0.0
    m.update(4.0, _pose(4.0), 0.1, None)
    assert m.centre is None and m.sway.any()  # the table is kept, the centre restarts
    m.update(4.01, _pose(4.01), None, np.r_[_sway(4.01)])
    assert not m.sway.any() and not m.sway_ahead(np.linspace(0, 1, 5)).any()
    assert not m.sway_rate().any()
