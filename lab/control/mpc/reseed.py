"""Posture re-seeding: the way out of a local minimum of the arm's plan.

The real-time iteration takes one Gauss-Newton step per tick from the previous plan, so
it follows the basin it is in. An arm that arrives at a target folded the wrong way (for
example the shoulder turned by pi and the elbow at its limit, with the target above the
shoulder) stays there: every plan stops short of the target, and no small step from it
gets closer, for whole holds of Experiment 1, while another posture reaches the target.

The rule, once per tick: when the plan's end has stopped more than ``short_m`` short of
its target for ``after_s``, the inverse kinematics (``lab.control.ik``, started from the
rest posture and from the shoulder turned towards the target) looks for joints that reach
the target from the plan's final base pose. When they reach it within ``reach_m`` (so
the miss is not the arm's reach), lie in another basin than the plan's final posture and
hold the arm there within its torque bound (so the miss is not the torque bound's), the
next tick starts from a
minimum-jerk joint path to them (``ArmMpc.warm_start``), and the plan follows that path
to its end (``Transit``). Then the rule waits ``cooldown_s`` before it may fire again.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

RESEED_BASIN_RAD = 0.5  # a re-seed posture this far from the plan's (any joint) is another basin


class Reseed:
    """When to re-seed the plan (module docstring); ``due`` once per MPC tick."""

    def __init__(self, short_m: float, after_s: float, cooldown_s: float, reach_m: float) -> None:
        self.short_m, self.after_s = float(short_m), float(after_s)
        self.cooldown_s, self.reach_m = float(cooldown_s), float(reach_m)
        self.count = 0  # re-seeds since the last reset
        self.reset()

    def reset(self) -> None:
        self._short_since: float | None = None
        self._last = -math.inf

    def due(self, t: float, short_m: float) -> bool:
        """Whether to look for a better posture now: the plan made at ``t`` stops
        ``short_m`` short of its target."""
        if not short_m > self.short_m:
            self._short_since = None
            return False
        if self._short_since is None:
            self._short_since = t
        return t - self._short_since >= self.after_s and t - self._last >= self.cooldown_s

    def fired(self, t: float) -> None:
        """A re-seed was made at ``t``."""
        self._last, self._short_since = t, None
        self.count += 1


def reseed_posture(
    ik: Any,
    arm_rnea: Any,
    tau_max: np.ndarray,
    target_end: np.ndarray,
    base_end: np.ndarray,
    q_end: np.ndarray,
    reach_m: float,
    load_kg: float = 0.0,
) -> np.ndarray | None:
    """Joints that reach ``target_end`` from the plan's final base pose ``base_end``
    within ``reach_m`` (``ik``: ``lab.control.ik.ArmIk``, started from the rest posture),
    in another basin than the plan's final posture ``q_end`` (a joint more than
    ``RESEED_BASIN_RAD`` away; in the same basin the plan is held back by its torque
    bound, not stuck), where the arm holds within ``tau_max`` (``arm_rnea``'s static
    torques, ``load_kg`` in the hand); None when there are none."""
    sol = ik.solve(target_end, base_end)
    if not sol.distance_m <= reach_m:
        return None
    if not np.max(np.abs(sol.q - q_end)) > RESEED_BASIN_RAD:
        return None
    z = np.zeros(len(q_end))
    tau = np.asarray(arm_rnea(base_end[3:5], sol.q, z, z, load_kg)).ravel()
    return None if np.any(np.abs(tau) > tau_max) else np.asarray(sol.q, dtype=float)


def min_jerk_duration(q: np.ndarray, q_goal: np.ndarray, omega_max: float, t_min: float) -> float:
    """The duration of the rest-to-rest minimum-jerk path from ``q`` to ``q_goal``: at least
    ``t_min``, and long enough that its peak joint speed ``15/8 |dq| / T`` stays within 90 %
    of ``omega_max``."""
    return max(float(t_min), 1.875 * float(np.abs(q_goal - q).max()) / (0.9 * omega_max))


def min_jerk_at(t: np.ndarray, q: np.ndarray, q_goal: np.ndarray,
                T: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Positions, speeds and accelerations (len(t), n) at times ``t`` (clipped to [0, T]) of
    the rest-to-rest minimum-jerk path ``q + (10 s^3 - 15 s^4 + 6 s^5) (q_goal - q)``,
    ``s = t / T``."""
    dq = q_goal - q
    s = (np.clip(t, 0.0, T) / T)[:, None]
    path = q + (10 * s**3 - 15 * s**4 + 6 * s**5) * dq
    speed = (30 * s**2 - 60 * s**3 + 30 * s**4) / T * dq
    acc = (60 * s - 180 * s**2 + 120 * s**3) / T**2 * dq
    return path, speed, acc


def min_jerk_path(t: np.ndarray, q: np.ndarray, q_goal: np.ndarray,
                  omega_max: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """``min_jerk_at`` over the times ``t`` from 0, for the path of ``min_jerk_duration``
    at least ``t[-1]`` long; the path's first part when it is longer."""
    return min_jerk_at(t, q, q_goal, min_jerk_duration(q, q_goal, omega_max, float(t[-1])))


class Transit:
    """A re-seed's joint path, followed to its end.

    A path longer than the horizon first leads away from the target: unwinding a shoulder
    turned by 4.7 rad moves the end-effector around the robot before it arrives, and a plan
    that sees only the first second of it prefers to stay where it is. So while a transit
    runs, the plan tracks the path's own end-effector, ``FK(b, q_path(t_k))`` at each node
    ``t_k`` (``ArmMpc``); at the path's end the arm holds the re-seed posture, which reaches
    the target. A target that moves by more than ``moved_m`` ends the transit early."""

    def __init__(self, moved_m: float = 0.03) -> None:
        self.moved_m = float(moved_m)
        self.reset()

    def reset(self) -> None:
        self._path: tuple[float, np.ndarray, np.ndarray, float, np.ndarray] | None = None

    def start(self, t: float, q: np.ndarray, q_goal: np.ndarray, omega_max: float,
              target: np.ndarray) -> None:  # fmt: skip
        """Begin the path from ``q`` to ``q_goal`` at time ``t`` for ``target`` (3,)."""
        T = min_jerk_duration(q, q_goal, omega_max, 0.5)
        self._path = (float(t), np.array(q, float), np.array(q_goal, float), T,
                      np.array(target, float))  # fmt: skip

    def joints(self, t: float, t_grid: np.ndarray, target: np.ndarray) -> np.ndarray | None:
        """The path's joints (len(t_grid), n) at ``t + t_grid``; None when no transit runs
        (none started, its end passed, or ``target`` (3,) moved away from the one it
        started for)."""
        if self._path is None:
            return None
        t0, q, q_goal, T, aim = self._path
        if t >= t0 + T or not float(np.linalg.norm(np.asarray(target) - aim)) <= self.moved_m:
            self._path = None
            return None
        return min_jerk_at(t - t0 + t_grid, q, q_goal, T)[0]

    @property
    def active(self) -> bool:
        return self._path is not None
