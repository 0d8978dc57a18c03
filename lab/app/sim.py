"""Headless ALMA simulation for the app: MuJoCo physics of the full robot on a scene.

The legs follow the selected locomotion policy at 50 Hz (``LocomotionController``: the
training env's observation terms on this one simulation) or, with no policy, hold the
nominal stance under the joint PD; the arm holds its posture with ``ArmHold`` (bias
compensation + PD) until the MPC lands. All mutation goes through ``AlmaSim`` methods
called from the sim loop thread (GUI callbacks only enqueue commands), so the state is
never touched concurrently.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from lab.control.hold import ArmHold
from lab.control.locomotion import LocomotionController, LocomotionInputs
from lab.learning.manifest import available_policies
from lab.learning.policy import LoadedPolicy, load_policy
from lab.robot import ARM_CONFIG_NAMES, build_alma
from lab.robot import constants as C
from lab.robot.conventions import JointLayout, base_pose_mj, set_base_pose_mj
from lab.robot.description import RobotDescription
from lab.robot.mujoco_model import build_mujoco
from lab.terrain import available_scenes, load_scene
from lab.wrench import wrench_to_com


@dataclass
class Push:
    force_world: np.ndarray  # (3,) N, applied at the base origin
    remaining_s: float


class AlmaSim:
    """ALMA with arm configuration ``arm`` standing on scene ``scene``."""

    STAND = "stand (joint PD, no policy)"

    def __init__(self, arm: str = "heavy", scene: str = "flat", policy: str | None = None):
        self.push: Push | None = None
        self.time = 0.0
        self.diverged = False
        self.policy: LoadedPolicy | None = None
        self.policy_name = self.STAND
        self.command = np.zeros(3)
        self._substep = 0
        self._build(arm, scene, keep_pose=False)
        if policy is not None:
            self.set_policy(policy)

    # -- policy and commands -------------------------------------------------------------
    def policy_names(self) -> list[str]:
        return [self.STAND, *available_policies()]

    def set_policy(self, name: str) -> None:
        """Switch the locomotion policy; on failure the previous one keeps running."""
        if name == self.STAND:
            self.policy, self.policy_name = None, name
            self.loco.set_policy(None)
            return
        entries = available_policies()
        if name not in entries:
            raise ValueError(f"unknown policy {name!r}; available: {self.policy_names()}")
        policy = load_policy(entries[name].path)  # raises PolicyLoadError (a ValueError)
        self.policy, self.policy_name = policy, name
        self.loco.set_policy(policy)

    def set_command(self, v_x: float, v_y: float, w_z: float) -> None:
        cmd = np.array([v_x, v_y, w_z], dtype=float)
        if not np.all(np.isfinite(cmd)) or np.hypot(v_x, v_y) > 1.0 or abs(w_z) > 1.0:
            raise ValueError("command must be finite with |v_xy| <= 1 m/s and |w_z| <= 1 rad/s")
        self.command = cmd

    # -- model --------------------------------------------------------------------------
    def _build(self, arm: str, scene: str, keep_pose: bool) -> None:
        if arm == "none" or arm not in ARM_CONFIG_NAMES:
            valid = [a for a in ARM_CONFIG_NAMES if a != "none"]
            raise ValueError(f"unknown arm configuration {arm!r}; valid: {valid}")
        if scene not in available_scenes():
            raise ValueError(f"unknown scene {scene!r}; valid: {available_scenes()}")
        sc = load_scene(scene)
        terrain = sc.build_grid().heightfield if sc.kind == "curriculum" else sc.build()
        desc = build_alma(arm)
        model = build_mujoco(desc, terrain)
        data = mujoco.MjData(model)
        xy, yaw = np.zeros(2), 0.0
        if keep_pose and hasattr(self, "data"):  # keep the place and heading, stand level
            pos, R = base_pose_mj(self.data.qpos[None])
            xy, yaw = pos[0, 0:2], float(np.arctan2(R[0, 1, 0], R[0, 0, 0]))
        mujoco.mj_resetDataKeyframe(model, data, model.key("stand").id)
        self.terrain = terrain
        ground = 0.0 if terrain is None else float(terrain.height_at(xy))
        base = np.array([[xy[0], xy[1], C.SPAWN_BASE_HEIGHT + ground]])
        set_base_pose_mj(data.qpos[None], base, np.array([yaw]))
        mujoco.mj_forward(model, data)
        self.desc: RobotDescription = desc
        self.model, self.data = model, data
        self.layout = JointLayout.of(desc)
        self.hold = ArmHold.of(desc)
        self.arm, self.scene = arm, scene
        self.base_body = model.body("base").id
        self.diverged = False
        self.loco = LocomotionController(model, desc, self.policy, terrain)
        self.decimation = self.loco.cfg.decimation
        self._substep = 0

    def set_arm(self, arm: str) -> None:
        """Rebuild with another arm configuration, keeping the base's place and heading."""
        self._build(arm, self.scene, keep_pose=True)

    def set_scene(self, scene: str) -> None:
        self._build(self.arm, scene, keep_pose=False)

    def reset(self) -> None:
        self._build(self.arm, self.scene, keep_pose=False)
        self.push = None

    def start_push(self, force_world: np.ndarray, duration_s: float) -> None:
        f = np.asarray(force_world, dtype=float)
        if f.shape != (3,) or not np.all(np.isfinite(f)) or not duration_s > 0.0:
            raise ValueError("a push needs a finite 3-D force and a positive duration")
        self.push = Push(f, float(duration_s))

    # -- stepping -----------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        m, d = self.model, self.data
        for _ in range(n):
            if self._substep % self.decimation == 0:
                if self.policy is None:
                    self.loco.stand(d)
                else:
                    self.loco.step(d, LocomotionInputs(self.command, np.zeros((5, 6))))
            self._substep += 1
            self.hold.apply(d)
            d.xfrc_applied[self.base_body] = 0.0
            if self.push is not None:
                w = np.concatenate([self.push.force_world, np.zeros(3)])[None]
                d.xfrc_applied[self.base_body] = wrench_to_com(
                    w, d.xpos[self.base_body][None], d.xipos[self.base_body][None]
                )[0]
                self.push.remaining_s -= m.opt.timestep
                if self.push.remaining_s <= 0.0:
                    self.push = None
            mujoco.mj_step(m, d)
            self.time += m.opt.timestep
            if not np.all(np.isfinite(d.qpos)):
                self.diverged = True
                break

    def body_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """World positions (nbody, 3) and quaternions (nbody, 4) (w, x, y, z)."""
        return self.data.xpos.copy(), self.data.xquat.copy()

    @property
    def fallen(self) -> bool:
        up = self.data.xmat[self.base_body].reshape(3, 3)[:, 2]
        return bool(up[2] < 0.5)
