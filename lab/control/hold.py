"""Arm posture hold: MuJoCo bias compensation + joint PD, for standing and tests.

    tau_arm = qfrc_bias[arm] + Kp (q_ref - q) - Kd qdot            (clipped to +-effort)

``qfrc_bias`` holds gravity and Coriolis/centrifugal forces of the current state, so the
arm holds its posture whatever the base does (up to the PD error). It is not the MPC's
computed-torque controller; it exists so every arm configuration can stand still.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from lab.robot.arm import require_arm
from lab.robot.conventions import JointLayout
from lab.robot.description import RobotDescription


@dataclass
class ArmHold:
    layout: JointLayout
    q_ref: np.ndarray  # (n_arm,) joint targets
    effort: np.ndarray  # (n_arm,) torque limits
    kp: float = 60.0
    kd: float = 4.0

    @staticmethod
    def of(desc: RobotDescription, kp: float = 60.0, kd: float = 4.0) -> ArmHold:
        arm = require_arm(desc, "to hold")
        effort = np.array([j.effort for j in desc.joints() if j.group == "arm"])
        return ArmHold(JointLayout.of(desc), np.array(arm.rest_q), effort, kp, kd)

    def torque(self, data: mujoco.MjData) -> np.ndarray:
        L = self.layout
        tau = (
            data.qfrc_bias[L.arm_v]
            + self.kp * (self.q_ref - data.qpos[L.arm_q])
            - self.kd * data.qvel[L.arm_v]
        )
        return np.clip(tau, -self.effort, self.effort)

    def apply(self, data: mujoco.MjData) -> None:
        data.ctrl[self.layout.arm_ctrl] = self.torque(data)
