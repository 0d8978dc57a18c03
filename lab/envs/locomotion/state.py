"""``LocoState``: everything observation and reward terms read, for N robots (numpy).

The training env fills it from a ``mujoco.batch.Batch`` of the bare ANYmal; the app and
the experiments fill it from one ``MjData`` of the full ALMA (arm attached). Terms only see
this struct, so they compute unchanged on both. All arrays are (N, ...), float64; frames
are in the names (``_w`` world, ``_b`` base). The arrays may as well be torch tensors, on
any device (``lab.arrays``): ``state_from_arrays`` then returns tensors.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from lab.arrays import Array, copy, namespace
from lab.envs.locomotion.gait import LegGeometry, leg_fk
from lab.robot import constants as C
from lab.robot.conventions import JointLayout, base_pose_mj, base_twist_mj


@dataclass(frozen=True)
class ModelIndex:
    """Where ALMA's locomotion-relevant quantities sit in a compiled MuJoCo model (any arm
    configuration): joint slices, body ids, leg actuators, leg geometry."""

    layout: JointLayout
    base_body: int
    shank_bodies: np.ndarray  # (4,) bodies carrying the feet (LF, RF, LH, RH)
    collision_bodies: np.ndarray  # thighs and base: contacts there are penalised
    foot_geoms: np.ndarray  # (4,)
    leg_actuators: np.ndarray  # (12,)
    geometry: LegGeometry

    @staticmethod
    def of(model: mujoco.MjModel, layout: JointLayout) -> ModelIndex:
        legs = C.LEGS
        return ModelIndex(
            layout=layout,
            base_body=model.body("base").id,
            shank_bodies=np.array([model.body(f"{leg}_SHANK").id for leg in legs]),
            collision_bodies=np.array(
                [model.body("base").id] + [model.body(f"{leg}_THIGH").id for leg in legs]
            ),
            foot_geoms=np.array([model.geom(f"{leg}_foot").id for leg in legs]),
            leg_actuators=np.array([model.actuator(j).id for j in C.LEG_JOINTS]),
            geometry=LegGeometry.from_model(model),
        )


@dataclass
class LocoState:
    base_pos_w: Array  # (N, 3) base origin (geometric centre)
    R_wb: Array  # (N, 3, 3)
    lin_vel_b: Array  # (N, 3)
    ang_vel_b: Array  # (N, 3)
    lin_vel_w: Array  # (N, 3)
    q: Array  # (N, 12) leg joints
    qd: Array  # (N, 12)
    tau: Array  # (N, 12) leg actuator torques
    foot_pos_w: Array  # (N, 4, 3) foot-sphere centres
    foot_force_w: Array  # (N, 4, 3) contact force on each shank (foot) body
    body_contact: Array  # (N, 5) |force| > 1 N on base / thighs
    base_contact: Array  # (N,) bool
    extras: dict[str, Array] = field(default_factory=dict)

    @property
    def num(self) -> int:
        return self.base_pos_w.shape[0]

    @property
    def gravity_b(self) -> Array:
        """(N, 3) unit gravity direction in the base frame: R^T (0, 0, -1)."""
        return -self.R_wb[:, 2, :]

    @property
    def foot_contact(self) -> Array:
        return namespace(self.foot_force_w).linalg.norm(self.foot_force_w, axis=-1) > 1.0

    @property
    def yaw(self) -> Array:
        return namespace(self.R_wb).arctan2(self.R_wb[:, 1, 0], self.R_wb[:, 0, 0])


def state_from_arrays(
    idx: ModelIndex,
    qpos: Array,
    qvel: Array,
    actuator_force: Array,
    cfrc_ext: Array,
    xfrc_applied: Array,
) -> LocoState:
    """Build the state from raw MuJoCo arrays of N simulations: qpos (N, nq), qvel (N, nv),
    actuator_force (N, nu), cfrc_ext and xfrc_applied (N, nbody, 6).

    MuJoCo's ``cfrc_ext`` (rotation first, then force, world axes) holds contact forces
    *plus* ``xfrc_applied``; subtracting the latter's force leaves the contact force."""
    L = idx.layout
    xp = namespace(qpos)
    base_pos, R = base_pose_mj(qpos)
    lin_vel_w, ang_vel_b = base_twist_mj(qvel)
    lin_vel_b = xp.einsum("nji,nj->ni", R, lin_vel_w)
    q = qpos[:, L.leg_q]
    feet_b = leg_fk(idx.geometry, q)
    foot_pos_w = base_pos[:, None, :] + xp.einsum("nij,nkj->nki", R, feet_b)
    force_w = cfrc_ext[:, :, 3:6] - xfrc_applied[:, :, 0:3]
    body_force = xp.linalg.norm(force_w[:, idx.collision_bodies], axis=-1)
    return LocoState(
        base_pos_w=base_pos,
        R_wb=R,
        lin_vel_b=lin_vel_b,
        ang_vel_b=ang_vel_b,
        lin_vel_w=lin_vel_w,
        q=copy(q),
        qd=copy(qvel[:, L.leg_v]),
        tau=copy(actuator_force[:, idx.leg_actuators]),
        foot_pos_w=foot_pos_w,
        foot_force_w=copy(force_w[:, idx.shank_bodies]),
        body_contact=body_force > 1.0,
        base_contact=body_force[:, 0] > 1.0,
    )
