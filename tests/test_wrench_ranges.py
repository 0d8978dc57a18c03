"""The generator's default range covers the wrench of every arm configuration."""

from __future__ import annotations

import numpy as np

from lab.wrench import DEFAULT_W_MAX, DEFAULT_W_MIN
from lab.wrench.derive_ranges import ARMS, envelope


def test_default_range_covers_every_arm_configuration():
    env = envelope(samples=600, seed=1)
    lo, hi = env["all"]
    assert np.all(np.array(DEFAULT_W_MIN) < lo), (DEFAULT_W_MIN, lo)
    assert np.all(np.array(DEFAULT_W_MAX) > hi), (DEFAULT_W_MAX, hi)
    # and the range is not absurdly wide: within 2x of the envelope's half-width + 25 N/Nm
    half_env = (hi - lo) / 2.0
    half_gen = (np.array(DEFAULT_W_MAX) - np.array(DEFAULT_W_MIN)) / 2.0
    assert np.all(half_gen < 2.0 * half_env + 25.0)


def test_heavier_payload_pulls_harder():
    env = envelope(samples=300, seed=2)
    fz_min = {arm: env[arm][0][2] for arm in ARMS}
    # static weight: light 7.4 kg < wrist +1.8 < brick +2.3 < heavy +3 kg
    assert fz_min["light"] > fz_min["wrist"] > fz_min["brick"] > fz_min["heavy"]
    # the bare arm's weight alone (7.374 kg) bounds |Fz| from below when static
    assert env["light"][1][2] < -7.374 * 9.81 * 0.8
