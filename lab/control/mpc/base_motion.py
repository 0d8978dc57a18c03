"""What the base does under the locomotion policy, as the MPC's base model needs it: the pose
it rests at and the ripple its gait adds, estimated online from the measured base.

The base's height, roll and pitch ``y = (p_z, r_x, r_y)`` are modelled as a rest pose plus a
gait-locked ripple plus a transient that decays at the fitted rates ``kappa``::

    y(t) = y_rest + r(phi(t)) + (y(t0) - y_rest - r(phi(t0))) exp(-kappa (t - t0))

- ``y_rest``: the measured ``y`` less the ripple, low-pass filtered with time constant
  ``tau_rest``: ``y_rest += (y - r(phi) - y_rest) (1 - exp(-dt / tau_rest))``. A base
  carrying an arm keeps the sag and tilt of the arm's load, not the nominal pose.
- ``r(phi)``: the ripple, a function of the cycle phase ``phi`` in [0, 2 pi), held in
  ``bins`` equal bins, each the running mean of ``y - y_rest`` measured in it,
  ``r_b += beta (y - y_rest - r_b)`` at every visit, read with linear interpolation
  between bin centres. A trot rocks the base by the same amounts at the same point of
  every cycle, so the arm can make up for it in advance.
- The clock: a cycle starts when the gait phase given (the trajectory generator's phase
  of the first leg) wraps from 2 pi to 0; ``phi(t) = omega (t - t_start)`` with
  ``omega = 2 pi / T`` and ``T`` the cycle's period, averaged over cycles
  (``omega += 0.3 (2 pi / T_last - omega)`` at each start); over the horizon
  ``phi(t0 + s) = phi(t0) + omega s``. The policy varies its legs' frequencies within a
  cycle, so time since the cycle's start forecasts the rocking better than the leg's
  phase itself does.

Without a gait phase (a standing robot, the stance PD, a welded base) the ripple is zero.
"""

from __future__ import annotations

import math

import numpy as np


class BaseMotion:
    """Online estimate of the base's rest pose and gait ripple (module docstring)."""

    def __init__(self, tau_rest: float = 0.5, bins: int = 32, beta: float = 0.2) -> None:
        if not tau_rest > 0.0:
            raise ValueError(f"tau_rest must be > 0 s, got {tau_rest}")
        if not 4 <= bins <= 1024:
            raise ValueError(f"bins must be in [4, 1024], got {bins}")
        if not 0.0 < beta <= 1.0:
            raise ValueError(f"beta must be in (0, 1], got {beta}")
        self.tau_rest, self.bins, self.beta = float(tau_rest), int(bins), float(beta)
        self.reset()

    def reset(self) -> None:
        self.rest: np.ndarray | None = None  # (3,) [p_z, roll, pitch]
        self.table = np.zeros((self.bins, 3))  # ripple per phase bin
        self.omega = 0.0  # rad/s, 2 pi over the gait cycle's period
        self._t: float | None = None
        self._phase: float | None = None  # the clock's phase (below)
        self._raw: float | None = None  # the gait's last phase
        self._cycle_t: float | None = None  # when the gait's phase last wrapped

    def update(self, t: float, y: np.ndarray, phase: float | None) -> None:
        """Take the measured ``y = (p_z, roll, pitch)`` at time ``t`` (s) and the gait
        phase then (None: no gait; the ripple and its clock are forgotten)."""
        y = np.asarray(y, dtype=float)
        gait = phase is not None and math.isfinite(phase)
        r_now = self.ripple(np.array([self._phase]))[0] if self._phase is not None else 0.0
        if self.rest is None or self._t is None or t < self._t:
            self.rest = y - r_now
        else:
            a = 1.0 - math.exp(-(t - self._t) / self.tau_rest)
            self.rest += a * (y - r_now - self.rest)
        if phase is None or not gait:
            self.table[:] = 0.0
            self.omega, self._phase, self._cycle_t, self._raw = 0.0, None, None, None
        else:
            phase = phase % (2.0 * math.pi)
            if self._raw is not None and phase < self._raw - math.pi:  # a new gait cycle
                if self._cycle_t is not None and t > self._cycle_t:
                    rate = 2.0 * math.pi / (t - self._cycle_t)
                    self.omega = rate if self.omega == 0.0 else 0.7 * self.omega + 0.3 * rate
                self._cycle_t = t
            self._raw = phase
            if self._cycle_t is None or self.omega == 0.0:
                self._phase = None  # no clock yet: a whole cycle has not been seen
            else:
                self._phase = min(self.omega * (t - self._cycle_t), 2.0 * math.pi - 1e-9)
                b = int(self._phase / (2.0 * math.pi) * self.bins) % self.bins
                self.table[b] += self.beta * (y - self.rest - self.table[b])
        self._t = t

    def ripple(self, phases: np.ndarray) -> np.ndarray:
        """``r(phi)`` (M, 3) at the phases (M,), interpolated between bin centres."""
        u = (np.asarray(phases, dtype=float) % (2.0 * math.pi)) / (2.0 * math.pi) * self.bins
        u = u - 0.5
        i0 = np.floor(u).astype(int)
        f = (u - i0)[:, None]
        return (1.0 - f) * self.table[i0 % self.bins] + f * self.table[(i0 + 1) % self.bins]

    def forecast(self, s: np.ndarray) -> np.ndarray:
        """``y_rest + r(phi(t0 + s))`` (M, 3) at the offsets ``s`` (M,) from the last update:
        the pose the base model's transient decays to at each time (the rest pose alone
        without a gait)."""
        rest = self.rest if self.rest is not None else np.zeros(3)
        s = np.asarray(s, dtype=float)
        if self._phase is None:
            return np.tile(rest, (s.size, 1))
        return rest + self.ripple(self._phase + self.omega * s)
