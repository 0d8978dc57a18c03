"""Posture re-seeding: the way out of a local minimum of the arm's plan.

The real-time iteration takes one Gauss-Newton step per tick from the previous plan, so
it follows the basin it is in. An arm that arrives at a target folded the wrong way (for
example the shoulder turned by pi and the elbow at its limit, with the target above the
shoulder) stays there: every plan stops short of the target, and no small step from it
gets closer. The measured case (heavy arm, rough ground, Experiment 1): the plan's end
stayed 0.15-0.17 m short for three 5-s holds while a posture 0.17 m from the shoulder
reached the target.

The rule, once per tick: when the plan's end has stopped more than ``short_m`` short of
its target for ``after_s``, the inverse kinematics (``lab.control.ik``, started from the
rest posture and from the shoulder turned towards the target) looks for joints that reach
the target from the plan's final base pose. When they reach it within ``reach_m`` (so
the miss is not the arm's reach), lie in another basin than the plan's final posture and
hold the arm there within its torque bound (so the miss is not the torque bound's), the
next tick starts from a
minimum-jerk joint path to them (``ArmMpc.warm_start``). Then the rule waits
``cooldown_s`` before it may fire again.
"""

from __future__ import annotations

import math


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
