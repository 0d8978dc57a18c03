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

The sway: a trot also rocks the base sideways, back and forth and about its yaw axis. With
the planar pose ``(p_x, p_y, r_z)`` given, its deviation from a low-pass filtered centre
``c`` (the same filter, time constant ``tau_rest``) is tabulated per phase bin like the
ripple: ``sigma_b += beta (d - sigma_b)`` with ``d = (R_z(c_yaw)^T (p_xy - c_xy),
r_z - c_yaw)`` (heading frame). The MPC's base follows its command as a smooth motion, so
what it needs is the sway still to come, relative to now, turned into the world frame::

    delta(s) = (R_z(r_z) (sigma_xy(phi(t0 + s)) - sigma_xy(phi(t0))),
                sigma_yaw(phi(t0 + s)) - sigma_yaw(phi(t0)))

and the sway's own velocity now, ``omega d sigma / d phi`` (heading frame), which the
measured twist carries on top of the smooth motion. The centre's filter takes the
measured pose less the table's periodic part (the table less its mean), so a steady
offset learned in every bin alike does not feed back into the centre. The sway is meant
for a base that stands: a walking one lags its centre by an offset that changes with its
speed, so the caller stops feeding it while the base walks.

Without a gait phase (a standing robot, the stance PD, a welded base) the ripple and the
sway are zero.
"""

from __future__ import annotations

import math

import numpy as np


def interp_bins(table: np.ndarray, phases: np.ndarray) -> np.ndarray:
    """A per-phase table (bins, m) read at the phases (M,), linear between bin centres
    (periodic): (M, m)."""
    bins = table.shape[0]
    u = (np.asarray(phases, dtype=float) % (2.0 * math.pi)) / (2.0 * math.pi) * bins - 0.5
    i0 = np.floor(u).astype(int)
    f = (u - i0)[:, None]
    return (1.0 - f) * table[i0 % bins] + f * table[(i0 + 1) % bins]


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
        self.centre: np.ndarray | None = None  # (3,) filtered [p_x, p_y, yaw] (world)
        self.sway = np.zeros((self.bins, 3))  # sway per phase bin (heading frame)
        self._yaw = 0.0  # the last measured yaw
        self.omega = 0.0  # rad/s, 2 pi over the gait cycle's period
        self._t: float | None = None
        self._phase: float | None = None  # the clock's phase (below)
        self._raw: float | None = None  # the gait's last phase
        self._cycle_t: float | None = None  # when the gait's phase last wrapped

    def update(
        self, t: float, y: np.ndarray, phase: float | None, planar: np.ndarray | None = None
    ) -> None:
        """Take the measured ``y = (p_z, roll, pitch)`` at time ``t`` (s), the gait phase
        then (None: no gait; the ripple, the sway and their clock are forgotten) and,
        optionally, the planar pose ``(p_x, p_y, yaw)`` (world) whose sway is tabulated
        (None: the sway table is kept but not fed, and the centre restarts from the next
        pose given; a walking base's centre lags it by a changing offset)."""
        y = np.asarray(y, dtype=float)
        gait = phase is not None and math.isfinite(phase)
        have = self._phase is not None
        r_now = self.ripple(np.array([self._phase]))[0] if have else 0.0
        fresh = self.rest is None or self._t is None or t < self._t
        a = 1.0 if fresh or self._t is None else 1.0 - math.exp(-(t - self._t) / self.tau_rest)
        if self.rest is None or fresh:
            self.rest = y - r_now
        else:
            self.rest += a * (y - r_now - self.rest)
        d = None
        if planar is None:
            self.centre = None  # re-centred when the planar pose comes back
        else:
            d = self._sway_update(np.asarray(planar, dtype=float), a, fresh, have)
        if phase is None or not gait:
            self.table[:] = 0.0
            self.sway[:] = 0.0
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
                if d is not None:
                    self.sway[b] += self.beta * (d - self.sway[b])
        self._t = t

    def _sway_update(self, planar: np.ndarray, a: float, fresh: bool, have: bool) -> np.ndarray:
        """Filter the centre with gain ``a`` and return the deviation ``d`` (heading frame)
        of ``planar`` from it (module docstring)."""
        yaw = planar[2]
        if self.centre is not None:  # unwrap next to the centre
            yaw = self.centre[2] + math.remainder(yaw - self.centre[2], 2.0 * math.pi)
        self._yaw = yaw
        p = np.array([planar[0], planar[1], yaw])
        # the periodic part only: the table's mean is the centre's lag behind a walking base
        s_now = self._sway_at(np.array([self._phase]))[0] - self.sway.mean(0) if have else 0.0 * p
        if self.centre is None or fresh:
            self.centre = p - self._to_world(s_now, yaw)
        else:
            self.centre += a * (p - self._to_world(s_now, self.centre[2]) - self.centre)
        c, s = math.cos(self.centre[2]), math.sin(self.centre[2])
        dx, dy = p[0] - self.centre[0], p[1] - self.centre[1]
        return np.array([c * dx + s * dy, -s * dx + c * dy, p[2] - self.centre[2]])

    @staticmethod
    def _to_world(v: np.ndarray, yaw: float) -> np.ndarray:
        """A heading-frame ``(x, y, yaw)`` offset turned into the world frame."""
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])

    def ripple(self, phases: np.ndarray) -> np.ndarray:
        """``r(phi)`` (M, 3) at the phases (M,), interpolated between bin centres."""
        return interp_bins(self.table, phases)

    def _sway_at(self, phases: np.ndarray) -> np.ndarray:
        """``sigma(phi)`` (M, 3) at the phases (M,), heading frame."""
        return interp_bins(self.sway, phases)

    @property
    def phase(self) -> float | None:
        """The clock's phase at the last update (rad), None before a whole gait cycle."""
        return self._phase

    def sway_ahead(self, s: np.ndarray) -> np.ndarray:
        """``delta(s)`` (M, 3) = world ``(dx, dy, dyaw)`` of the sway still to come at the
        offsets ``s`` (M,) from the last update (module docstring); zeros without a gait."""
        s = np.asarray(s, dtype=float)
        if self._phase is None:
            return np.zeros((s.size, 3))
        rel = self._sway_at(self._phase + self.omega * s) - self._sway_at(np.array([self._phase]))
        c, sn = math.cos(self._yaw), math.sin(self._yaw)
        return np.stack(
            [c * rel[:, 0] - sn * rel[:, 1], sn * rel[:, 0] + c * rel[:, 1], rel[:, 2]], axis=1
        )

    def sway_rate(self) -> np.ndarray:
        """The sway's velocity now (3,), ``omega d sigma / d phi`` in the heading frame
        (``(v_x, v_y, w_z)``), from the slope of the interpolated table; zeros without a
        gait."""
        if self._phase is None:
            return np.zeros(3)
        h = math.pi / self.bins  # half a bin: the slope of the segment the phase is in
        ends = self._sway_at(np.array([self._phase - h, self._phase + h]))
        return self.omega * (ends[1] - ends[0]) / (2.0 * h)

    def forecast(self, s: np.ndarray) -> np.ndarray:
        """``y_rest + r(phi(t0 + s))`` (M, 3) at the offsets ``s`` (M,) from the last update:
        the pose the base model's transient decays to at each time (the rest pose alone
        without a gait)."""
        rest = self.rest if self.rest is not None else np.zeros(3)
        s = np.asarray(s, dtype=float)
        if self._phase is None:
            return np.tile(rest, (s.size, 1))
        return rest + self.ripple(self._phase + self.omega * s)
