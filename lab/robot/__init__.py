"""ALMA from one description: ANYmal C (example-robot-data URDF) + a DynaArm-like arm.

``build_alma(arm)`` returns the ``RobotDescription``; from it
``lab.robot.mujoco_model.build_mujoco``, ``lab.robot.pinocchio_model.build_pinocchio``
and ``lab.robot.casadi_kinematics.arm_fk_function`` make the simulation model, the
dynamics model and the arm's symbolic forward kinematics. ``lab.robot.conventions`` is the
only place that knows how MuJoCo and Pinocchio differ (quaternion order, base velocity
frames). Importing this package loads neither MuJoCo, Pinocchio nor CasADi.
"""

from lab.robot.arm import (
    ARM_CONFIG_NAMES,
    ARM_CONFIGS,
    ARMED_CONFIG_NAMES,
    require_arm,
    resolve_arm_config,
)
from lab.robot.build import build_alma
from lab.robot.description import ArmSpec, Body, Geom, Joint, RobotDescription

__all__ = [
    "ARMED_CONFIG_NAMES",
    "ARM_CONFIGS",
    "ARM_CONFIG_NAMES",
    "ArmSpec",
    "Body",
    "Geom",
    "Joint",
    "RobotDescription",
    "build_alma",
    "require_arm",
    "resolve_arm_config",
]
