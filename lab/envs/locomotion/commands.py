"""Base velocity commands (v_x, v_y, w_z) for training: held ones and changing ones.

A joystick holds a command for seconds; the arm MPC's base command moves all the time.
A policy trained only on held commands meets the MPC's stream out of distribution, so the
sampler mixes two kinds of episode (chosen at every reset):

- **held** (probability ``1 - changing_prob``): a new target every ``held_time`` seconds,
  reached at once;
- **changing** (``changing_prob``): a new target every ``resample_time`` seconds; with
  probability ``flip_prob`` it is the current command reversed and rescaled
  (``-c * U(0.5, 1.2)``, the sign changes of an MPC whose target moved behind the robot),
  otherwise a fresh draw. The command then steps to it at once (probability ``step_prob``)
  or ramps towards it along a straight line at ``a ~ U(ramp_lin_acc)`` m/s^2 on
  (v_x, v_y) and ``a * max_yaw / max_lin`` rad/s^2 on w_z:

      d = c_target,xy - c_xy,   c_xy <- c_xy + d min(1, a dt / |d|)
      c_wz <- c_wz + clip(c_target,wz - c_wz, -a_w dt, a_w dt)

In both kinds a target is zero (standing) with probability ``standing_prob``. A fresh
target has a uniformly random heading, |v_xy| = max_lin * sqrt(U(0, 1)) (uniform over the
disc) and w_z ~ U(-max_yaw, max_yaw). Every command satisfies |v_xy| <= max_lin and
|w_z| <= max_yaw.

The stream keeps numpy arrays, or tensors like ``tensor_like`` (device and dtype, drawing
from a ``torch.Generator``): ``lab.arrays``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lab.arrays import (
    Array,
    draw_random,
    draw_uniform,
    flatnonzero,
    like,
    namespace,
    zeros,
)
from lab.envs.locomotion.config import CommandConfig

__all__ = ["CommandStream"]


def _check(cfg: CommandConfig) -> None:
    def rng_ok(r: tuple[float, float], lo: float) -> bool:
        return len(r) == 2 and bool(np.all(np.isfinite(r))) and lo <= r[0] <= r[1]

    for k in ("standing_prob", "changing_prob", "flip_prob", "step_prob"):
        p = getattr(cfg, k)
        if not (0.0 <= p <= 1.0):
            raise ValueError(f"commands.{k} must be a probability in [0, 1]; got {p!r}")
    for k in ("held_time", "resample_time"):
        if not rng_ok(getattr(cfg, k), 1e-3):
            raise ValueError(f"commands.{k} must be (low, high) s with 0 < low <= high")
    if not rng_ok(cfg.ramp_lin_acc, 1e-6):
        raise ValueError("commands.ramp_lin_acc must be (low, high) m/s^2 with 0 < low <= high")
    if not (cfg.max_lin > 0.0 and cfg.max_yaw >= 0.0):
        raise ValueError("commands.max_lin must be > 0 and commands.max_yaw >= 0")


class CommandStream:
    """Commands of ``num`` robots, advanced once per policy step of ``dt`` seconds.

    ``cfg`` is the distribution (see the module docstring) and ``rng`` the random stream
    (the env hands its own): a numpy ``Generator``, or a ``torch.Generator`` with a
    ``tensor_like`` tensor.
    """

    def __init__(
        self, cfg: CommandConfig, num: int, dt: float, rng: Any, tensor_like: Array = None
    ):
        _check(cfg)
        self.cfg, self.num, self.dt, self.rng = cfg, num, dt, rng
        self._ref = ref = np.zeros(()) if tensor_like is None else tensor_like
        self.command = zeros(ref, (num, 3))  # (N, 3) the command the policy sees
        self.target = zeros(ref, (num, 3))  # (N, 3) what the command moves to
        self.acc = zeros(ref, (num, 2)) + np.inf  # (N, 2) rate bounds: |c_xy'|, |c_wz'|
        self.timer = zeros(ref, (num,))  # s until the next target
        self.changing = self.timer < 0.0  # (N,) bool episode kind (changing), all False

    def _fresh(self, k: int) -> Array:
        c, rng, ref = self.cfg, self.rng, self._ref
        xp = namespace(ref)
        ang = draw_uniform(rng, -np.pi, np.pi, (k,), ref)
        speed = c.max_lin * xp.sqrt(draw_uniform(rng, 0.0, 1.0, (k,), ref))
        yaw = draw_uniform(rng, -c.max_yaw, c.max_yaw, (k,), ref)
        return xp.stack([speed * xp.cos(ang), speed * xp.sin(ang), yaw], axis=-1)

    def _retarget(self, ids: Array) -> None:
        c, k, rng, ref = self.cfg, int(ids.shape[0]), self.rng, self._ref
        xp = namespace(ref)
        tgt = self._fresh(k)
        ch = self.changing[ids]
        flip = ch & (draw_random(rng, (k,), ref) < c.flip_prob)
        n_flip = int(flip.sum())
        tgt[flip] = -self.command[ids[flip]] * draw_uniform(rng, 0.5, 1.2, (n_flip, 1), ref)
        lin = xp.linalg.norm(tgt[:, 0:2], axis=-1, keepdims=True)
        tgt[:, 0:2] *= xp.clip(c.max_lin / xp.clip(lin, 1e-12, None), None, 1.0)
        tgt[:, 2] = xp.clip(tgt[:, 2], -c.max_yaw, c.max_yaw)
        tgt[draw_random(rng, (k,), ref) < c.standing_prob] = 0.0
        a = draw_uniform(rng, *c.ramp_lin_acc, (k,), ref)
        a[~ch | (draw_random(rng, (k,), ref) < c.step_prob)] = np.inf
        self.acc[ids] = xp.stack([a, a * c.max_yaw / c.max_lin], axis=-1)
        self.target[ids] = tgt
        span = xp.where(ch[:, None], like(ref, c.resample_time), like(ref, c.held_time))
        self.timer[ids] = draw_uniform(rng, span[:, 0], span[:, 1], (k,), ref)
        self.command[ids[~ch]] = tgt[~ch]
        self._move(ids)

    def _move(self, ids: Array) -> None:
        xp = namespace(self._ref)
        ids = ids[self.changing[ids]]  # a held command stays as set (evaluations write it)
        lim = self.acc[ids] * self.dt  # (k, 2)
        d = self.target[ids] - self.command[ids]
        dist = xp.linalg.norm(d[:, 0:2], axis=-1)
        d[:, 0:2] *= xp.clip(lim[:, 0] / xp.clip(dist, 1e-12, None), None, 1.0)[:, None]
        d[:, 2] = xp.clip(d[:, 2], -lim[:, 1], lim[:, 1])
        self.command[ids] += d

    def reset(self, ids: Array) -> None:
        """New episodes for ``ids``: draw their kind and a first target, reached at once."""
        k = int(ids.shape[0])
        self.changing[ids] = draw_random(self.rng, (k,), self._ref) < self.cfg.changing_prob
        self.command[ids] = 0.0
        self._retarget(ids)
        self.command[ids] = self.target[ids]  # the first target holds from the start

    def step(self) -> None:
        """Advance every robot's command by one policy step."""
        self.timer -= self.dt
        due = flatnonzero(self.timer <= 0.0)
        moving = flatnonzero(self.timer > 0.0)
        if moving.shape[0]:
            self._move(moving)
        if due.shape[0]:
            self._retarget(due)

    def hold(self, command: Array) -> None:
        """Set every robot's command to ``command`` ((3,) or (N, 3)) and hold it until the
        next reset (evaluations that script the command)."""
        self.command[:] = like(self._ref, command)
        self.target[:] = self.command
        self.timer[:] = np.inf
