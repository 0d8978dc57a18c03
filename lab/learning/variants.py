"""The student variants' names (``lab.learning.student`` builds them): ``ours`` and the
ablations ``current_prediction``, ``instantaneous``, ``no_wrench`` and ``no_unobserved``.
A module of its own so that command lines can name them without importing torch."""

from __future__ import annotations

from typing import Literal, get_args

StudentVariant = Literal[
    "ours", "current_prediction", "instantaneous", "no_wrench", "no_unobserved"
]
VARIANTS: tuple[str, ...] = get_args(StudentVariant)
