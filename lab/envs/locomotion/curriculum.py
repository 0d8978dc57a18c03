"""The training curricula: each robot's terrain level and wrench level, moved when its
episode ends.

A robot is **promoted** when its episode ran its full length while tracking its command
(mean tracking reward per step above 0.5; standing still scores about 0.2) and
**demoted** when it fell. Its terrain level moves one row up or down; a robot that solved
the hardest row goes to a random one (legged_gym's rule). Its wrench level (the upper end
of ``WrenchConfig.episode_scale``) moves by ``curriculum_step``, within
``[curriculum_start, 1]``.
"""

from __future__ import annotations

from typing import Any

from lab.arrays import as_index, draw_integers, namespace
from lab.envs.locomotion.config import WrenchConfig


def promotions(tracking: Any, length: Any, fell: Any, max_length: Any) -> tuple[Any, Any]:
    """(up, down) of finished robots: ``tracking`` their mean tracking reward per step,
    ``length`` their episode length in steps, ``fell`` whether they were terminated."""
    survived = ~fell & (length >= max_length)
    return survived & (tracking > 0.5), fell


def wrench_levels(level: Any, step: Any, w: WrenchConfig) -> Any:
    """The wrench levels after a move of ``step`` (+1 promoted, -1 demoted, 0 kept)."""
    return namespace(level).clip(level + w.curriculum_step * step, w.curriculum_start, 1.0)


def terrain_levels(level: Any, step: Any, num_rows: int, rng: Any) -> Any:
    """The terrain rows after a move of ``step``; one past the hardest row draws a random
    row from ``rng``."""
    xp = namespace(level)
    lvl = level + as_index(step)
    again = draw_integers(rng, 0, num_rows, (int(level.shape[0]),), step)
    return xp.clip(xp.where(lvl >= num_rows, again, lvl), 0, num_rows - 1)
