"""Confidence intervals over seeds and the verdict a claim gets from them.

Every compared figure is a linear combination of per-variant means over seeds,
``D = c_0 + sum_i c_i mean(x_i)``, with the sign chosen so that the paper's direction is
``D > 0`` (for "A below B": ``mean(B) - mean(A)``; for "A withstands at least F":
``mean(A) - F``; for "A rises less than B": ``(B_2 - B_1) - (A_2 - A_1)``). The seeds of
different variants are independent samples, so the 95 % interval is Welch's::

    se^2 = sum_i c_i^2 s_i^2 / n_i
    nu   = se^4 / sum_i (c_i^2 s_i^2 / n_i)^2 / (n_i - 1)      (Welch-Satterthwaite)
    D +- t_{0.975, nu} se

with ``s_i`` the sample standard deviation of ``x_i`` (``n_i - 1`` in the denominator). A
group of one seed has no spread: the interval is then unbounded. Where every group's
spread is zero the interval is the point ``D``.

The verdict of one comparison:

- ``reproduced``: the interval lies above zero;
- ``same direction, not significant``: ``D > 0`` but the interval holds zero;
- ``opposite direction``: ``D <= 0`` and the interval holds zero;
- ``opposite, significant``: the interval lies below zero.

A claim made of several comparisons (each of several variants below another) takes the
worst of its comparisons' verdicts, in the order above. A claim judged on a figure
without seeds (a yes or no condition) can say only which way it went: ``same direction,
not significant`` or ``opposite direction``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

REPRODUCED = "reproduced"
SAME = "same direction, not significant"
OPPOSITE = "opposite direction"
OPPOSITE_SIGNIFICANT = "opposite, significant"
VERDICTS = (REPRODUCED, SAME, OPPOSITE, OPPOSITE_SIGNIFICANT)  # best first


def t_quantile(p: float, nu: float) -> float:
    """The ``p`` quantile of Student's t with ``nu`` degrees of freedom."""
    from scipy.stats import t

    return float(t.ppf(p, nu))


@dataclass(frozen=True)
class Interval:
    """A combination's estimate ``value`` and its 95 % interval ``[lo, hi]``."""

    value: float
    lo: float
    hi: float

    @property
    def verdict(self) -> str:
        if self.lo > 0.0:
            return REPRODUCED
        if self.hi < 0.0:
            return OPPOSITE_SIGNIFICANT
        return SAME if self.value > 0.0 else OPPOSITE


def combine(terms: Iterable[tuple[float, Sequence[float] | np.ndarray]], const: float = 0.0,
            conf: float = 0.95) -> Interval:  # fmt: skip
    """``const + sum c mean(x)`` over ``terms`` of ``(c, x)`` with Welch's interval
    (module docstring)."""
    value, var, dof_den = const, 0.0, 0.0
    unbounded = False
    for c, xs in terms:
        x = np.asarray(xs, dtype=float)
        if x.size == 0:
            raise ValueError("a group without values has no mean")
        value += c * float(x.mean())
        if c == 0.0:
            continue
        if x.size == 1:
            unbounded = True
            continue
        v = c * c * float(x.var(ddof=1)) / x.size
        var += v
        dof_den += v * v / (x.size - 1)
    if unbounded:
        return Interval(value, -math.inf, math.inf)
    if var == 0.0:
        return Interval(value, value, value)
    nu = var * var / dof_den
    half = t_quantile(0.5 + conf / 2.0, nu) * math.sqrt(var)
    return Interval(value, value - half, value + half)


def mean_interval(xs: Sequence[float] | np.ndarray, conf: float = 0.95) -> Interval:
    """The mean of ``xs`` with its t interval."""
    return combine([(1.0, xs)], conf=conf)


def worst(verdicts: Iterable[str]) -> str:
    """The worst of several comparisons' verdicts (``VERDICTS``, best first)."""
    found = [VERDICTS.index(v) for v in verdicts]
    if not found:
        raise ValueError("no verdicts to combine")
    return VERDICTS[max(found)]


def direction_only(holds: bool) -> str:
    """The verdict of a yes-or-no figure without seeds: its direction alone."""
    return SAME if holds else OPPOSITE
