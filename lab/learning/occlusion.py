"""Occluding horizons of the wrench observation (paper Sec. IV-H).

An occluded horizon k (0.0, 0.2, ..., 0.8 s ahead: columns 6k..6k+5 of a wrench group)
reads, per column, a fresh sample of N(mean, std^2) of the policy's observation
normaliser for that column at every step: the input keeps its usual statistics and
carries no information. The app's per-horizon sliders (``LocomotionController``) and the
occlusion experiment (the training env) both go through ``occlude_wrench``.
"""

from __future__ import annotations

from collections.abc import MutableMapping, Sequence

import numpy as np
import torch

WRENCH_GROUPS = ("wrench", "wrench_noisy")  # the teacher's and the student's


def occlusion_columns(horizons: Sequence[int]) -> np.ndarray:
    """Columns of a wrench group (5 horizons x 6) that horizons ``horizons`` fill."""
    ks = [int(k) for k in horizons]
    bad = [k for k in ks if not 0 <= k < 5]
    if bad:
        raise ValueError(f"occluded horizons {bad}: a horizon index is 0-4 (0.0 ... 0.8 s)")
    if not ks:
        return np.zeros(0, dtype=int)
    return np.concatenate([np.arange(6 * k, 6 * k + 6) for k in ks])


def occlude_wrench(
    groups: MutableMapping[str, torch.Tensor],
    policy,
    horizons: Sequence[int],
    rng: np.random.Generator,
) -> None:
    """Replace, in place and for every robot (rows), the occluded horizons of each wrench
    group that ``policy`` normalises (``LoadedPolicy.group_stats``) by samples of its
    normaliser's running mean and standard deviation."""
    cols = occlusion_columns(horizons)
    stats_of = getattr(policy, "group_stats", None)
    if not cols.size or not callable(stats_of):
        return
    for g in WRENCH_GROUPS:
        stats = stats_of(g) if g in groups.keys() else None
        if not isinstance(stats, tuple):
            continue
        mean, std = stats
        x = groups[g]
        z = rng.standard_normal((x.shape[0], cols.size)).astype(np.float32)
        x[:, cols] = mean[cols] + std[cols] * torch.from_numpy(z)
