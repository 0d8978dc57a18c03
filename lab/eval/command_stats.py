"""How much a base velocity command flips: reversals with hysteresis, largest change over
a window. Shared by the deployment soak and the MPC benchmark and tests."""

from __future__ import annotations

import numpy as np

__all__ = ["REVERSAL_BAND", "count_reversals", "max_change"]

REVERSAL_BAND = 0.05  # m/s, rad/s: hysteresis of a command reversal


def count_reversals(x: np.ndarray, band: float = REVERSAL_BAND) -> np.ndarray:
    """Reversals per column of ``x`` (T, M): crossings from above +band to below -band or
    back (hysteresis, so noise around zero does not count)."""
    x = np.asarray(x, dtype=float).reshape(len(x), -1)
    out = np.zeros(x.shape[1], dtype=int)
    for j in range(x.shape[1]):
        sign = 0
        for v in x[:, j]:
            s = 1 if v > band else (-1 if v < -band else 0)
            if s and sign and s != sign:
                out[j] += 1
            if s:
                sign = s
    return out


def max_change(cmd: np.ndarray, dt: float, window_s: float = 0.1) -> tuple[float, float]:
    """Largest change of a command sequence (T, 3) sampled every ``dt`` over ``window_s``:
    (norm of the (v_x, v_y) change, |w_z| change)."""
    k = max(1, round(window_s / dt))
    if cmd.shape[0] <= k:
        return 0.0, 0.0
    d = cmd[k:] - cmd[:-k]
    return float(np.linalg.norm(d[:, 0:2], axis=1).max()), float(np.abs(d[:, 2]).max())
