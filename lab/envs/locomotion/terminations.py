"""Termination terms: when a training episode ends before its time-out.

Each term returns an (N,) boolean array (numpy or torch, like its inputs: ``lab.arrays``);
an episode ends when any is set.
"""

from __future__ import annotations

import math

from lab.arrays import Array, namespace
from lab.envs.locomotion.observations import HeightLookup
from lab.envs.locomotion.state import LocoState


def tilted(s: LocoState, max_tilt_deg: float) -> Array:
    """The base's z axis more than ``max_tilt_deg`` from the world's vertical."""
    return s.gravity_b[:, 2] > -math.cos(math.radians(max_tilt_deg))


def too_low(s: LocoState, terrain: HeightLookup, min_height: float) -> Array:
    """The base origin less than ``min_height`` (m) above the terrain under it."""
    return s.base_pos_w[:, 2] - terrain.height_at(s.base_pos_w[:, 0:2]) < min_height


def non_finite(qpos: Array) -> Array:
    """A simulation whose state is no longer finite."""
    xp = namespace(qpos)
    return ~xp.all(xp.isfinite(qpos), axis=-1)


def terminated(
    s: LocoState, qpos: Array, terrain: HeightLookup, max_tilt_deg: float, min_height: float
) -> Array:
    """Tilted, too low, the base touching something, or a non-finite state."""
    return (
        tilted(s, max_tilt_deg)
        | too_low(s, terrain, min_height)
        | s.base_contact
        | non_finite(qpos)
    )
