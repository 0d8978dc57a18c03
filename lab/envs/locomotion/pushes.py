"""Announced step pushes: horizontal step forces on the base, known before they act.

The paper's push experiment (Sec. IV-F) announces a 1 s lateral step force in the wrench
prediction. The smooth polynomial generator never produces a step, so a teacher trained
only on it meets the announced step out of distribution and withstands no more with the
warning than without it. With ``WrenchConfig.step_pushes > 0`` each robot also receives,
at random times, a step force of random horizontal direction that becomes part of the
OBSERVED wrench: it is applied while it lasts and shows in every prediction horizon that
reaches it, so the policy sees it coming ``lead`` seconds ahead (the longest horizon is
0.8 s, so any lead above that shows the whole onset).

Per robot at most one push is scheduled or acting at a time. While none is, a new one is
scheduled with probability ``rate * dt`` per step: it starts ``lead ~ U(lead_range)``
after now, lasts ``duration ~ U(duration_range)`` and has a magnitude
``U(force_range) * scale`` (the env passes its wrench curriculum level as ``scale``).
Times are the env's episode times; :meth:`reset` clears the robots that restart. The
schedule is numpy arrays, or tensors like ``tensor_like`` (``lab.arrays``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lab.arrays import Array, draw_random, draw_uniform, flatnonzero, namespace, zeros

__all__ = ["StepPushes"]


def _range(value: tuple[float, float], name: str, lo: float) -> tuple[float, float]:
    a, b = (float(v) for v in value)
    if not (np.isfinite(a) and np.isfinite(b) and lo <= a <= b):
        raise ValueError(f"{name} must be (low, high) with {lo} <= low <= high; got {value!r}")
    return a, b


class StepPushes:
    """Scheduler of announced horizontal step forces for ``num`` robots.

    ``rate`` is the expected number of new pushes per second while none is pending (>= 0;
    0 never pushes). ``force_range``, ``duration_range`` and ``lead_range`` are
    ``(low, high)`` bounds of the magnitude (N, before ``scale``), of the duration (s,
    low > 0) and of the time (s) from scheduling to onset. ``rng`` is the random stream
    (the env hands a child of its own): a numpy ``Generator``, or a ``torch.Generator``
    with a ``tensor_like`` tensor.
    """

    def __init__(
        self,
        num: int,
        rate: float,
        force_range: tuple[float, float],
        duration_range: tuple[float, float],
        lead_range: tuple[float, float],
        rng: Any,
        tensor_like: Array = None,
    ) -> None:
        if not (np.isfinite(rate) and rate >= 0.0):
            raise ValueError(f"step push rate must be a finite number >= 0 (1/s); got {rate!r}")
        self.rate = float(rate)
        self.force_range = _range(force_range, "step_push_force", 0.0)
        self.duration_range = _range(duration_range, "step_push_duration", 1e-3)
        self.lead_range = _range(lead_range, "step_push_lead", 0.0)
        self.rng = rng
        self._ref = ref = np.zeros(()) if tensor_like is None else tensor_like
        self.start = zeros(ref, (num,)) + np.inf  # episode time of the onset (inf: none pending)
        self.end = zeros(ref, (num,)) - np.inf
        self.force = zeros(ref, (num, 3))  # world frame, horizontal

    def reset(self, ids: Array) -> None:
        self.start[ids] = np.inf
        self.end[ids] = -np.inf
        self.force[ids] = 0.0

    def step(self, t: Array, dt: float, scale: Array) -> None:
        """Schedule new pushes at episode times ``t`` (N,) with magnitudes times ``scale``."""
        if self.rate == 0.0:
            return
        rng, ref = self.rng, self._ref
        xp = namespace(ref)
        free = t >= self.end
        new = flatnonzero(free & (draw_random(rng, (t.shape[0],), ref) < self.rate * dt))
        k = int(new.shape[0])
        if not k:
            return
        start = t[new] + draw_uniform(rng, *self.lead_range, (k,), ref)
        self.start[new] = start
        self.end[new] = start + draw_uniform(rng, *self.duration_range, (k,), ref)
        ang = draw_uniform(rng, -np.pi, np.pi, (k,), ref)
        mag = draw_uniform(rng, *self.force_range, (k,), ref) * scale[new]
        self.force[new] = xp.stack([mag * xp.cos(ang), mag * xp.sin(ang), mag * 0.0], axis=-1)

    def wrench_world(self, t: Array) -> Array:
        """(N, 6) wrench at episode times ``t`` (N,): the force while a push acts, else 0."""
        on = (t >= self.start) & (t < self.end)
        w = zeros(self._ref, (t.shape[0], 6))
        w[:, 0:3] = namespace(w).where(on[:, None], self.force, 0.0)
        return w
