"""The floating-base arm MPC of paper Sec. III-B (eq. 2-3), solved by real-time iteration.

Modules:
    config    ``MpcConfig``, ``MpcWeights``, ``BaseModelParams`` (the fitted base model of
              eq. 3), ``MpcResult`` (one tick's plan), ``MpcStatus``; the state layout
    base_motion  ``BaseMotion``: the base's rest pose and gait ripple, estimated online
    ocp       the optimal control problem: model, cost, constraints, transcription
    solvers   the real-time iteration on HPIPM, IPOPT for comparisons, code generation
    arm_mpc   ``ArmMpc``: build once per arm configuration, ``step`` every tick
"""

from lab.control.mpc.arm_mpc import ArmMpc
from lab.control.mpc.base_motion import BaseMotion
from lab.control.mpc.config import (
    I_C,
    I_V,
    NB,
    NB_U,
    NXB,
    SOLVERS,
    BaseModelParams,
    MpcConfig,
    MpcResult,
    MpcStatus,
    MpcWeights,
)
from lab.control.mpc.ocp import lagged_command_step

__all__ = [
    "I_C",
    "I_V",
    "NB",
    "NB_U",
    "NXB",
    "SOLVERS",
    "ArmMpc",
    "BaseModelParams",
    "BaseMotion",
    "MpcConfig",
    "MpcResult",
    "MpcStatus",
    "MpcWeights",
    "lagged_command_step",
]
