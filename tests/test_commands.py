"""Training base commands: held and changing episodes (``lab.envs.locomotion.commands``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from lab.arrays import to_numpy
from lab.envs.locomotion.commands import CommandStream
from lab.envs.locomotion.config import CommandConfig
from lab.eval.command_stats import count_reversals, max_change

DT = 0.02


# the stream on numpy arrays, and on float64 torch tensors drawing from a torch.Generator
BACKENDS = ("numpy", "torch")


def _run(cfg: CommandConfig, n: int = 400, seconds: float = 20.0, seed: int = 0, xp="numpy"):
    if xp == "torch":
        g = torch.Generator().manual_seed(seed)
        s = CommandStream(cfg, n, DT, g, tensor_like=torch.zeros((), dtype=torch.float64))
        s.reset(torch.arange(n))
    else:
        s = CommandStream(cfg, n, DT, np.random.default_rng(seed))
        s.reset(np.arange(n))
    out = [to_numpy(s.command)]
    for _ in range(round(seconds / DT)):
        s.step()
        out.append(to_numpy(s.command))
    return s, np.array(out)  # (T, n, 3)


@pytest.mark.parametrize("xp", BACKENDS)
def test_commands_stay_in_the_policy_range_and_are_seeded(xp):
    cfg = CommandConfig()
    s, c = _run(cfg, xp=xp)
    assert np.all(np.linalg.norm(c[..., 0:2], axis=-1) <= cfg.max_lin + 1e-12)
    assert np.all(np.abs(c[..., 2]) <= cfg.max_yaw + 1e-12)
    _, again = _run(cfg, xp=xp)
    np.testing.assert_array_equal(c, again)
    _, other = _run(cfg, seed=1, xp=xp)
    assert not np.array_equal(c, other)
    assert 0.5 < to_numpy(s.changing).mean() < 0.7  # changing_prob 0.6 of 400 episodes


@pytest.mark.parametrize("xp", BACKENDS)
def test_held_episodes_hold_and_changing_ones_change_ramp_and_reverse(xp):
    cfg = CommandConfig()
    s, c = _run(cfg, xp=xp)
    held, ch = ~to_numpy(s.changing), to_numpy(s.changing)
    d = np.abs(np.diff(c, axis=0))  # (T-1, n, 3)
    # a held command changes only at its 4-8 s targets: at most 20 s / 4 s = 5 changes
    changes_held = (d[:, held].max(axis=-1) > 1e-12).sum(axis=0)
    assert changes_held.max() <= 5
    # a changing episode gets a new target every 0.5-4 s: >= 5 targets in 20 s, and
    # ramps (many small steps, at most a_max dt = 0.04 m/s in (v_x, v_y)) as well as steps
    moving = np.linalg.norm(np.diff(c[:, ch, 0:2], axis=0), axis=-1)
    ramp_steps = (moving > 1e-12) & (moving <= cfg.ramp_lin_acc[1] * DT + 1e-12)
    assert ramp_steps.sum(axis=0).mean() > 50
    assert (moving > 0.1).sum() > 0  # and steps
    # sign changes: a changing episode reverses its commands far more often than a held one
    rev_ch = np.mean([count_reversals(c[:, i]).sum() for i in np.flatnonzero(ch)])
    rev_held = np.mean([count_reversals(c[:, i]).sum() for i in np.flatnonzero(held)])
    assert rev_ch > 2.0 * rev_held and rev_ch > 3.0
    # a standing share: exactly zero commands in both kinds
    zero = np.all(c == 0.0, axis=-1)
    assert 0.08 < zero[:, held].mean() < 0.25 and 0.05 < zero[:, ch].mean() < 0.25


@pytest.mark.parametrize("xp", BACKENDS)
def test_the_changing_stream_looks_like_the_mpc_command(xp):
    """Ramps within the MPC's rate range (0.25-2 m/s^2) and steps: over 0.1 s a changing
    command moves by up to a whole step (like a hand-over) and by ramp-sized amounts."""
    cfg = dataclasses.replace(CommandConfig(), changing_prob=1.0, step_prob=0.0)
    _, c = _run(cfg, n=50, xp=xp)
    lin, yaw = max_change(c[:, 0], DT)
    assert lin <= 2.0 * 0.1 + 1e-9
    assert yaw <= 2.0 * 0.1 + 1e-9


def test_hold_scripts_the_command():
    s = CommandStream(CommandConfig(), 3, DT, np.random.default_rng(0))
    s.reset(np.arange(3))
    s.hold(np.array([0.3, 0.0, 0.1]))
    for _ in range(1000):
        s.step()
    np.testing.assert_array_equal(s.command, np.tile([0.3, 0.0, 0.1], (3, 1)))


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("changing_prob", 1.5, "changing_prob must be a probability"),
        ("resample_time", (2.0, 1.0), "resample_time must be"),
        ("ramp_lin_acc", (0.0, 1.0), "ramp_lin_acc must be"),
        ("max_lin", 0.0, "max_lin must be > 0"),
    ],
)
def test_bad_command_config_is_rejected(field, value, match):
    cfg = dataclasses.replace(CommandConfig(), **{field: value})
    with pytest.raises(ValueError, match=match):
        CommandStream(cfg, 2, DT, np.random.default_rng(0))
