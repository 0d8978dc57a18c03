"""A push on the deployed robot's base: a constant force for a while, which the policy's
wrench observation may show ahead of time (an announced push), and the fall watch that
counts the robot going down."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.wrench import HORIZONS_S, wrench_to_com

UP_TILT_DEG = 30.0  # a fallen robot counts as up again below this tilt...
UP_HOLD_S = 1.0  # ...held this long


@dataclass
class Push:
    """A force on the base origin (world frame) from ``start`` for ``duration`` s (sim
    time); the policy sees it ``announce`` s ahead in its wrench observation."""

    force_world: np.ndarray
    start: float
    duration: float
    announce: float = 0.0

    @staticmethod
    def checked(force_world: np.ndarray, now: float, duration_s: float, announce_s: float,
                delay_s: float) -> Push:  # fmt: skip
        """The push of ``force_world`` (N) for ``duration_s`` from ``delay_s`` after
        ``now``; ``ValueError`` for a force that is not finite or above 1000 N, or times
        out of their ranges."""
        f = np.asarray(force_world, dtype=float).reshape(-1)
        if f.shape != (3,) or not np.all(np.isfinite(f)) or np.linalg.norm(f) > 1000.0:
            raise ValueError("a push needs a finite 3-D force of at most 1000 N")
        if not (0.0 < duration_s <= 10.0 and 0.0 <= announce_s <= 2.0 and 0.0 <= delay_s <= 10.0):
            raise ValueError("push duration in (0, 10] s, announce in [0, 2] s, delay in [0, 10] s")
        return Push(f, now + delay_s, float(duration_s), float(announce_s))

    def force_at(self, t: float) -> np.ndarray:
        on = self.start <= t < self.start + self.duration
        return self.force_world if on else np.zeros(3)

    def announced_at(self, t_now: float, t: float) -> np.ndarray:
        """What the prediction for time ``t`` shows at time ``t_now``."""
        return self.force_at(t) if t - t_now <= self.announce + 1e-9 else np.zeros(3)

    def predicted_b(self, t_now: float, R_wb: np.ndarray) -> np.ndarray:
        """(N_HORIZONS, 6) the push as the wrench observation shows it at ``t_now``, in the
        base frame (force rows only)."""
        out = np.zeros((len(HORIZONS_S), 6))
        for k, h in enumerate(HORIZONS_S):
            out[k, 0:3] = R_wb.T @ self.announced_at(t_now, t_now + h)
        return out

    def xfrc(self, t: float, origin: np.ndarray, com: np.ndarray) -> np.ndarray:
        """MuJoCo's ``xfrc_applied`` row (6,) of the push at ``t`` on a body with origin
        ``origin`` and centre of mass ``com`` (world)."""
        w = np.concatenate([self.force_at(t), np.zeros(3)])[None]
        return wrench_to_com(w, origin[None], com[None])[0]

    def over(self, t: float) -> bool:
        return t > self.start + self.duration


class FallWatch:
    """Counts falls: a fall is counted when the robot goes down, and again only after it
    has been up (tilt below ``UP_TILT_DEG``) for ``UP_HOLD_S`` (a robot rolling over passes
    upright for an instant). ``falls`` holds the sim times of the falls since the reset."""

    def __init__(self) -> None:
        self.falls: list[float] = []
        self._down = False
        self._up_since: float | None = None

    @property
    def down(self) -> bool:
        """The robot is down: it fell and has not been up long enough since."""
        return self._down

    def update(self, t: float, down: bool, tilt_deg: float) -> bool:
        """Whether a new fall starts at ``t`` (``down``: the fall test holds now)."""
        new = down and not self._down
        if new:
            self.falls.append(round(t, 3))
        if down or tilt_deg > UP_TILT_DEG:
            self._up_since = None
        elif self._up_since is None:
            self._up_since = t
        recovered = self._up_since is not None and t - self._up_since >= UP_HOLD_S
        self._down = down or (self._down and not recovered)
        return new
