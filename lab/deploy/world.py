"""The deployed robot's world: ALMA with one arm configuration, standing on one scene,
as a MuJoCo model and data."""

from __future__ import annotations

import mujoco
import numpy as np

from lab.robot import build_alma
from lab.robot import constants as C
from lab.robot.conventions import JointLayout, set_base_pose_mj
from lab.robot.description import RobotDescription
from lab.robot.mujoco_model import build_mujoco
from lab.tasks import TaskSpec
from lab.terrain import HeightField, load_scene

World = tuple[RobotDescription, mujoco.MjModel, mujoco.MjData, HeightField | None]


def build_world(
    arm: str,
    scene: str,
    carry: tuple[mujoco.MjData, JointLayout] | None = None,
    task: TaskSpec | None = None,
) -> World:
    """(description, model, data, terrain or None) of ALMA with ``arm`` on ``scene`` and
    ``task``'s objects (``lab.tasks``; their joints come after the robot's), forwarded.
    The robot stands at its ``stand`` keyframe at the spawn point (the origin,
    ``SPAWN_BASE_HEIGHT`` above the ground), or, with ``carry`` (the data and joint layout
    of a world it replaces: a switch mid-walk), the base and legs carry on exactly (pose,
    velocity, leg controls) and only the new arm starts at its rest posture."""
    sc = load_scene(scene)
    terrain = sc.build_grid().heightfield if sc.kind == "curriculum" else sc.build()
    desc = build_alma(arm)
    extend = None if task is None or task.name == "reach" else task.extend
    model = build_mujoco(desc, terrain, extend=extend)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("stand").id)
    L = JointLayout.of(desc)
    if carry is not None:
        old, L_old = carry
        for new_s, old_s in ((L.base_q, L_old.base_q), (L.leg_q, L_old.leg_q)):
            data.qpos[new_s] = old.qpos[old_s]
        for new_s, old_s in ((L.base_v, L_old.base_v), (L.leg_v, L_old.leg_v)):
            data.qvel[new_s] = old.qvel[old_s]
        data.ctrl[L.leg_ctrl] = old.ctrl[L_old.leg_ctrl]
    else:
        ground = 0.0 if terrain is None else float(terrain.height_at(np.zeros(2)))
        base = np.array([[0.0, 0.0, C.SPAWN_BASE_HEIGHT + ground]])
        set_base_pose_mj(data.qpos[None], base, np.zeros(1))
    mujoco.mj_forward(model, data)
    return desc, model, data, terrain
