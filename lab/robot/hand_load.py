"""A known load in the hand: a point mass at the end-effector frame ``ee`` of a Pinocchio
model of ALMA.

A held object of mass ``m`` whose centre sits at the end-effector point adds, to the
inertia of the joint that carries the ``ee`` frame, the point inertia
``(m, c = p_ee, I_c = 0)`` (``p_ee`` the frame's translation in that joint's frame). The
controllers that model the load (the arm's computed torque, the wrench prediction, the
MPC's torque bound) all add it this way, so they agree on what the hand carries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

MAX_KNOWN_LOAD_KG = 20.0  # the largest load a model may be told it carries


def check_load_kg(kg: float) -> float:
    """``kg`` as a float, or a ``ValueError`` saying the range when it is not a number of
    kg in ``[0, MAX_KNOWN_LOAD_KG]``."""
    try:
        m = float(kg)
    except (TypeError, ValueError):
        m = math.nan
    if not (math.isfinite(m) and 0.0 <= m <= MAX_KNOWN_LOAD_KG):
        raise ValueError(f"a known payload is 0-{MAX_KNOWN_LOAD_KG:g} kg; got {kg!r}")
    return m


@dataclass(frozen=True)
class HandLoad:
    """Where the hand's load sits in one Pinocchio model: the joint carrying the ``ee``
    frame (``joint``), the frame's translation in that joint's frame (``at``, m) and the
    joint body's own inertia without a load (``bare``)."""

    joint: int
    at: np.ndarray
    bare: pin.Inertia

    @classmethod
    def of(cls, model: pin.Model) -> HandLoad:
        """The load point of ``model`` (which must have an ``ee`` frame)."""
        if not model.existFrame("ee"):
            raise ValueError("the model has no 'ee' frame to hold a load at")
        ee = model.frames[model.getFrameId("ee")]
        j = int(ee.parentJoint)
        return cls(j, ee.placement.translation.copy(), model.inertias[j].copy())

    def apply(self, model: pin.Model, kg: float) -> float:
        """Set the load of ``model`` to ``kg`` (checked by ``check_load_kg``; 0 removes
        it); the mass set."""
        m = check_load_kg(kg)
        model.inertias[self.joint] = self.bare + pin.Inertia(m, self.at, np.zeros((3, 3)))
        return m
