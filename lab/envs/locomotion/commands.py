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
"""

from __future__ import annotations

import numpy as np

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
    (the env hands its own).
    """

    def __init__(self, cfg: CommandConfig, num: int, dt: float, rng: np.random.Generator):
        _check(cfg)
        self.cfg, self.num, self.dt, self.rng = cfg, num, dt, rng
        self.command = np.zeros((num, 3))  # (N, 3) the command the policy sees
        self.target = np.zeros((num, 3))  # (N, 3) what the command moves to
        self.acc = np.full((num, 2), np.inf)  # (N, 2) rate bounds: |c_xy'|, |c_wz'|
        self.changing = np.zeros(num, dtype=bool)  # episode kind
        self.timer = np.zeros(num)  # s until the next target

    def _fresh(self, k: int) -> np.ndarray:
        c = self.cfg
        ang = self.rng.uniform(-np.pi, np.pi, k)
        speed = c.max_lin * np.sqrt(self.rng.uniform(0.0, 1.0, k))
        yaw = self.rng.uniform(-c.max_yaw, c.max_yaw, k)
        return np.stack([speed * np.cos(ang), speed * np.sin(ang), yaw], axis=-1)

    def _retarget(self, ids: np.ndarray) -> None:
        c, k = self.cfg, ids.size
        tgt = self._fresh(k)
        ch = self.changing[ids]
        flip = ch & (self.rng.uniform(size=k) < c.flip_prob)
        tgt[flip] = -self.command[ids[flip]] * self.rng.uniform(0.5, 1.2, (int(flip.sum()), 1))
        lin = np.linalg.norm(tgt[:, 0:2], axis=-1, keepdims=True)
        tgt[:, 0:2] *= np.minimum(1.0, c.max_lin / np.maximum(lin, 1e-12))
        tgt[:, 2] = np.clip(tgt[:, 2], -c.max_yaw, c.max_yaw)
        tgt[self.rng.uniform(size=k) < c.standing_prob] = 0.0
        a = self.rng.uniform(*c.ramp_lin_acc, k)
        a[~ch | (self.rng.uniform(size=k) < c.step_prob)] = np.inf
        self.acc[ids] = np.stack([a, a * c.max_yaw / c.max_lin], axis=-1)
        self.target[ids] = tgt
        span = np.where(ch[:, None], np.array(c.resample_time), np.array(c.held_time))
        self.timer[ids] = self.rng.uniform(span[:, 0], span[:, 1])
        self.command[ids[~ch]] = tgt[~ch]
        self._move(ids)

    def _move(self, ids: np.ndarray) -> None:
        ids = ids[self.changing[ids]]  # a held command stays as set (evaluations write it)
        lim = self.acc[ids] * self.dt  # (k, 2)
        d = self.target[ids] - self.command[ids]
        dist = np.linalg.norm(d[:, 0:2], axis=-1)
        d[:, 0:2] *= np.minimum(1.0, lim[:, 0] / np.maximum(dist, 1e-12))[:, None]
        d[:, 2] = np.clip(d[:, 2], -lim[:, 1], lim[:, 1])
        self.command[ids] += d

    def reset(self, ids: np.ndarray) -> None:
        """New episodes for ``ids``: draw their kind and a first target, reached at once."""
        self.changing[ids] = self.rng.uniform(size=ids.size) < self.cfg.changing_prob
        self.command[ids] = 0.0
        self._retarget(ids)
        self.command[ids] = self.target[ids]  # the first target holds from the start

    def step(self) -> None:
        """Advance every robot's command by one policy step."""
        self.timer -= self.dt
        due = np.flatnonzero(self.timer <= 0.0)
        moving = np.flatnonzero(self.timer > 0.0)
        if moving.size:
            self._move(moving)
        if due.size:
            self._retarget(due)

    def hold(self, command: np.ndarray) -> None:
        """Set every robot's command to ``command`` ((3,) or (N, 3)) and hold it until the
        next reset (evaluations that script the command)."""
        self.command[:] = command
        self.target[:] = self.command
        self.timer[:] = np.inf
