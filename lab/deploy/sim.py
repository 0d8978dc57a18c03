"""Headless ALMA simulation for the app and the experiments: the paper's whole loop.

Per physics step (200 Hz) of the full ALMA in MuJoCo:

* every ``mpc_every`` steps (100 Hz) the arm MPC (``ArmMpc``) plans the arm and the base
  velocity command towards the end-effector target (made reachable by ``ArmIk``);
* every 4 steps (50 Hz) the predicted arm wrench at t+[0, 0.2, ..., 0.8] s
  (``WrenchPredictor`` on the plan, plus an announced push if any) and the base command
  (the MPC's, or the manual override) feed the locomotion policy
  (``LocomotionController``: the training env's observation terms on this simulation);
  with no policy the legs hold the stance under the joint PD;
* the arm's computed-torque controller tracks the plan, corrected while the base stands
  for the measured base's deviation from the plan's base model (``BaseFeedback``; the
  next plan is seeded with the arm's state less that correction); the arm's reaction reaches
  the base through the physics; the wrench it exerts is measured at the mount.

All mutation goes through ``AlmaSim`` methods called from one thread (the viewer's GUI
callbacks only enqueue them), so the state is never touched concurrently.

``mpc_thread`` (the app's choice; the experiments run without it) pipelines the MPC one
MPC period behind the loop, and ``mpc_worker`` says where that solve runs, a thread or a
child process (``lab.deploy.mpc_runner``). The result is deterministic (the tick order
does not depend on timing) but not the same numbers as the sequential loop, where each
plan is used from the state it starts at. The process mode ticks the MPC as it was built:
a later change to the parent's ``stack.mpc`` attributes does not reach it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import mujoco
import numpy as np

from lab.control.arm_controller import ArmComputedTorque
from lab.control.hold import ArmHold
from lab.control.ik import ArmIk
from lab.control.locomotion import LocomotionController, LocomotionInputs
from lab.control.mpc import ArmMpc, MpcConfig, MpcResult
from lab.deploy.mpc_runner import MpcRunner
from lab.deploy.pushes import FallWatch, Push
from lab.deploy.readouts import Readouts, SimStats
from lab.deploy.target import TargetMotion
from lab.deploy.targeting import Targeting
from lab.deploy.world import build_world
from lab.dynamics.wrench_prediction import MountSensor, WrenchPredictor
from lab.envs.locomotion.terminations import tilted, too_low
from lab.learning.manifest import available_policies
from lab.learning.policy import LoadedPolicy
from lab.robot import ARMED_CONFIG_NAMES
from lab.robot.conventions import JointLayout, base_pose_mj
from lab.robot.description import RobotDescription
from lab.robot.mujoco_model import PAYLOAD_BODY
from lab.robot.spatial import base_pose_from
from lab.tasks import TaskSpec, TaskState
from lab.terrain import available_scenes
from lab.wrench import N_HORIZONS

_UNSTABLE = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
)


@dataclass
class _ArmStack:
    mpc: ArmMpc
    ik: ArmIk
    predictor: WrenchPredictor


COMMAND_SLEW = np.array([1.0, 1.0, 2.0])  # m/s^2, m/s^2, rad/s^2: base command rate limit


class AlmaSim(Readouts, Targeting):
    """ALMA with arm configuration ``arm`` on scene ``scene``, driven by ``policy``."""

    STAND = "stand (joint PD, no policy)"

    def __init__(
        self,
        arm: str = "heavy",
        scene: str = "flat",
        policy: str | None = None,
        mpc_every: int = 2,
        mpc_config: MpcConfig | None = None,
        mpc_thread: bool = False,
        mpc_worker: str = "thread",
        base_feedback: bool = True,
    ):
        self.mpc_config = mpc_config  # None: the MPC's defaults (the app's)
        self.mpc_runner = MpcRunner(mpc_config, mpc_thread, mpc_worker)  # module docstring
        self.push: Push | None = None
        self.time = 0.0
        self.diverged = False
        self.policy: LoadedPolicy | None = None
        self.policy_name = self.STAND
        self.manual_command: np.ndarray | None = None
        self.mpc_drives_base = True
        self.mpc_every = mpc_every
        self._base_feedback = base_feedback  # the arm's base-motion feedback (``BaseFeedback``)
        self.occlusion = np.zeros(N_HORIZONS, dtype=bool)
        self.stats = SimStats()
        self._stacks: dict[str, _ArmStack] = {}
        self.plan: MpcResult | None = None
        self.wrench_pred_b = np.zeros((N_HORIZONS, 6))
        self._physics_steps = 0  # since the sim was made
        # a student's decoded current external wrench on the base (base frame), else None
        self.wrench_decoded_b: np.ndarray | None = None
        self.command = np.zeros(3)
        self.fall_watch = FallWatch()  # the falls since the last reset (``falls``)
        self.payload_kg = 0.0  # hidden payload at the end-effector (MuJoCo only)
        self.reset_time = 0.0  # sim time of the last reset (or respawn)
        self.task_spec = TaskSpec()  # the task whose objects stand in the scene (lab.tasks)
        self.interaction_aware = False  # add a held contact's wrench to the prediction
        self.payload_known = False  # a carried object's mass enters controller and prediction
        self._substep = 0
        self._build(arm, scene, keep_pose=False)
        if policy is not None:
            self.set_policy(policy)

    # -- building --------------------------------------------------------------------------
    def _stack(self, desc: RobotDescription) -> _ArmStack:
        if desc.arm_config not in self._stacks:  # ~1.5 s to build: keep one per config
            self.mpc_runner.prepare(desc.arm_config)  # a child process builds its twin meanwhile
            self._note_lost_process()
            self._stacks[desc.arm_config] = _ArmStack(
                ArmMpc(desc, self.mpc_config), ArmIk(desc), WrenchPredictor(desc)
            )
        return self._stacks[desc.arm_config]

    def _build(self, arm: str, scene: str, keep_pose: bool) -> None:
        if arm not in ARMED_CONFIG_NAMES:
            raise ValueError(
                f"unknown arm configuration {arm!r}; valid: {list(ARMED_CONFIG_NAMES)}"
            )
        if scene not in available_scenes():
            raise ValueError(f"unknown scene {scene!r}; valid: {available_scenes()}")
        self._drop_mpc()
        old = (self.data, self.layout) if keep_pose and hasattr(self, "data") else None
        desc, model, data, terrain = build_world(arm, scene, old, self.task_spec)
        if old is None:
            self.fall_watch = FallWatch()  # a respawn: a new count
            self.command = np.zeros(3)  # and a robot at rest: no command left from before
            self.reset_time = self.time
        self.terrain = terrain
        self.desc: RobotDescription = desc
        self.model, self.data = model, data
        self.layout = JointLayout.of(desc)
        self.hold = ArmHold.of(desc)
        self.arm_ctrl = ArmComputedTorque(desc, model)
        self.arm_ctrl.use_base_feedback(self._base_feedback)
        self.stack = self._stack(desc)
        self.stack.predictor.set_payload(0.0)  # nothing is held in a new scene
        self.stack.mpc.reset()
        self.mpc_runner.mark_reset()
        self.plan = None
        self.arm, self.scene = arm, scene
        self.base_body = model.body("base").id
        self.ee_site = model.site("ee").id
        self.task = TaskState(self.task_spec, model, data, self.ee_site)
        if self.payload_kg > 0.0:  # a new model is built without it
            self._apply_payload()
        self.diverged = False
        self.loco = LocomotionController(model, desc, self.policy, terrain)
        self.wrench_decoded_b = None
        self._meas_b, self._meas_step = np.zeros(6), self._physics_steps  # none yet
        self._mount = MountSensor(desc, model)
        self.decimation = self.loco.cfg.decimation
        self._substep = 0
        # the target starts where the end-effector is
        self.target_asked_w = data.site_xpos[self.ee_site].copy()
        self.target_w = self.target_asked_w.copy()
        self.target_motion = TargetMotion()  # its velocity and preview
        self._projected_t = self.time  # when the reachable target was last found

    @property
    def base_feedback(self) -> bool:
        """Whether the arm makes up for the base's deviation from the plan (``BaseFeedback``)."""
        return self._base_feedback

    @base_feedback.setter
    def base_feedback(self, on: bool) -> None:
        self._base_feedback = bool(on)
        self.arm_ctrl.use_base_feedback(self._base_feedback)

    def set_arm(self, arm: str) -> None:
        """Rebuild model, controllers and MPC for another arm configuration, keeping the
        base's place and heading."""
        old = self.arm
        self._build(arm, self.scene, keep_pose=True)
        self._event("arm", {"from": old, "to": arm})

    def set_scene(self, scene: str) -> None:
        self._build(self.arm, scene, keep_pose=False)
        self._event("scene", {"to": scene})

    def reset(self) -> None:
        self._build(self.arm, self.scene, keep_pose=False)
        self.push = None
        self.loco.reset()
        self._event("reset", {})

    def set_task(self, spec: TaskSpec) -> None:
        """Rebuild the scene with ``spec``'s objects (``lab.tasks``); the robot respawns."""
        self.task_spec = spec
        self.reset()
        self._event("task", {"name": spec.name})

    def grasp(self) -> None:
        """Grasp the handle nearest the end-effector (``lab.tasks.Grasp.close``: a
        ``ValueError`` says why not, and nothing changes)."""
        grip = self.task.grasp.close(self.data)
        self._event("grasp", {"grip": grip})
        if self.payload_known:  # controller, prediction and the MPC (this tick on) carry it
            self.arm_ctrl.set_payload(self.task.held_mass_kg())
            self.stack.predictor.set_payload(self.task.held_mass_kg())

    def release(self) -> None:
        self.task.grasp.open(self.data)
        self.arm_ctrl.set_payload(0.0)
        self.stack.predictor.set_payload(0.0)
        self._event("release", {})

    def _event(self, kind: str, detail: dict) -> None:
        self.stats.events.append((self.time, kind, detail))

    # -- inputs ----------------------------------------------------------------------------
    def policy_names(self) -> list[str]:
        return [self.STAND, *available_policies()]

    def set_policy(self, name: str) -> None:
        """Switch the locomotion policy (its recurrent state and action history restart);
        on failure the previous policy keeps running and the error says why."""
        if name == self.STAND:
            policy = None
        else:
            entries = available_policies()
            if name not in entries:
                raise ValueError(f"unknown policy {name!r}; available: {self.policy_names()}")
            policy = entries[name].load()  # raises PolicyLoadError (a ValueError)
        self.use_policy(policy, name)

    def use_policy(self, policy: LoadedPolicy | None, name: str) -> None:
        """Drive the legs with an already loaded ``policy`` (None: stand), shown as ``name``,
        under the env configuration recorded with it; a checkpoint whose observation
        contract this code cannot meet raises ``PolicyLoadError`` and the previous policy
        keeps running."""
        self.loco.set_policy(policy)  # checks the contract first, changes nothing on failure
        self.wrench_decoded_b = None
        old = self.policy_name
        self.policy, self.policy_name = policy, name
        self.decimation = self.loco.cfg.decimation
        self._event("policy", {"from": old, "to": name})
        self.set_target(self.target_asked_w)  # whether the base walks decides what is reachable

    def set_manual_command(self, command: np.ndarray | None) -> None:
        """Override the MPC's base command with (v_x, v_y, w_z), or None to give it back."""
        if command is None:
            self.manual_command = None
            self.set_target(self.target_asked_w)  # the MPC may walk the base again
            return
        c = np.asarray(command, dtype=float).reshape(-1)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise ValueError(f"a command is 3 finite numbers (v_x, v_y, w_z), got {command!r}")
        if np.hypot(c[0], c[1]) > 0.5 + 1e-9 or abs(c[2]) > 0.5 + 1e-9:
            raise ValueError("command out of range: |v_xy| <= 0.5 m/s and |w_z| <= 0.5 rad/s")
        walked = self.base_can_walk
        self.manual_command = c
        if walked:
            self.set_target(self.target_asked_w)  # back to the arm's reach

    @property
    def base_can_walk(self) -> bool:
        """The MPC's base command drives a locomotion policy (not "stand", no manual
        command): the base can walk to a target beyond the arm's reach."""
        return self.policy is not None and self.mpc_drives_base and self.manual_command is None

    PAYLOAD_MAX_KG = 5.0

    def set_payload(self, kg: float) -> None:
        """A point mass of ``kg`` (0-5 kg) at the end-effector, in MuJoCo only: the MPC,
        the wrench prediction and the IK keep the arm's nominal model, so the measured
        mount wrench departs from the predicted one by the payload's weight and inertia
        (the dynamics mismatch a decoder of the external wrench should pick up). Kept
        across resets and arm switches."""
        m = float(kg)
        if not (math.isfinite(m) and 0.0 <= m <= self.PAYLOAD_MAX_KG):
            raise ValueError(
                f"payload must be a number of kg in [0, {self.PAYLOAD_MAX_KG:g}], got {kg!r}"
            )
        self.payload_kg = m
        self._apply_payload()
        self._event("payload", {"kg": m})

    def _apply_payload(self) -> None:
        bid = self.model.body(PAYLOAD_BODY).id
        self.model.body_mass[bid] = self.payload_kg
        self.model.body_inertia[bid] = 0.0  # a point mass at the end-effector
        # subtree masses and the other constants; mj_setConst runs at qpos0 on the data it
        # is given, so a scratch one keeps the simulation's state
        mujoco.mj_setConst(self.model, mujoco.MjData(self.model))
        mujoco.mj_forward(self.model, self.data)

    def set_occlusion(self, mask: np.ndarray) -> None:
        m = np.asarray(mask, dtype=bool).reshape(-1)
        if m.shape != (5,):
            raise ValueError("occlusion takes 5 flags, one per horizon 0.0, 0.2, ..., 0.8 s")
        self.occlusion = m

    def start_push(
        self,
        force_world: np.ndarray,
        duration_s: float,
        announce_s: float = 0.0,
        delay_s: float = 0.0,
    ) -> None:
        """Push the base with ``force_world`` (N, world) for ``duration_s`` starting
        ``delay_s`` from now; the policy sees it ``announce_s`` ahead (0 = unannounced)."""
        self.push = Push.checked(force_world, self.time, duration_s, announce_s, delay_s)
        f = self.push.force_world
        self._event("push", {"force": f.tolist(), "duration": duration_s, "announce": announce_s})

    # -- stepping --------------------------------------------------------------------------
    def _base_pose6(self) -> np.ndarray:
        pos, R = base_pose_mj(self.data.qpos[None])
        return base_pose_from(pos[0], R[0])

    def _mpc_tick(self) -> None:
        t0 = time.perf_counter()
        d, L = self.data, self.layout
        # the MPC's command state follows what the policy is given when that is not the
        # MPC's (a manual command, or a standing robot), so handing back is continuous;
        # without the base walking, the plan keeps the base where it is
        own = self.base_can_walk
        self.arm_ctrl.base_command = None if own else self.command.copy()
        state = (self._base_pose6(), d.qpos[L.arm_q].copy(), d.qvel[L.arm_v].copy())
        if self.arm_ctrl.last_correction is not None:  # seeded less it (``BaseFeedback``)
            dq, dqd = self.arm_ctrl.last_correction
            state = (state[0], state[1] - dq, state[2] - dqd)
        job = (self.stack.mpc, own, *state, self.target_preview(), self.time,
               self.base_twist_heading(), None if own else self.command.copy(),
               self.gait_phase(), self.arm_ctrl.payload_kg)  # fmt: skip
        for plan in self.mpc_runner.tick(job, self.desc.arm_config):
            self._take_plan(*plan)
        self._note_lost_process()
        self.stats.mpc_wait_ms = 1e3 * (time.perf_counter() - t0)

    def gait_phase(self) -> float | None:
        """The walking policy's gait phase (rad, its first leg's), None with no policy."""
        return None if self.policy is None else float(self.loco.tg.phase[0, 0])

    @property
    def mpc_thread(self) -> bool:
        """Whether the MPC is pipelined beside the loop (module docstring)."""
        return self.mpc_runner.pipelined

    @mpc_thread.setter
    def mpc_thread(self, on: bool) -> None:
        self.mpc_runner.pipelined = bool(on)

    @property
    def mpc_worker(self) -> str:
        """Where a pipelined MPC solves: ``"thread"`` or ``"process"``."""
        return self.mpc_runner.worker

    @property
    def mpc_pid(self) -> int | None:
        """The process id of the MPC's child process, if one runs."""
        return self.mpc_runner.pid

    def _note_lost_process(self) -> None:
        """Report a lost MPC child process once: the status and an event."""
        if self.mpc_runner.lost is not None:
            e, self.mpc_runner.lost = self.mpc_runner.lost, None
            self.stats.mpc_status = f"MPC process lost, solving in a thread: {e}"
            self._event("mpc_process_lost", {"error": e})

    def install_compiled_mpc(self) -> None:
        """Install the compiled QP construction of this arm's MPC, and of its twin in the
        child process, waiting until they are built (benchmarks: every timed tick then runs
        the same code)."""
        self.stack.mpc.solver.swap_compiled(None)
        for plan in self.mpc_runner.prepare(self.desc.arm_config, wait_compiled=True):
            self._take_plan(*plan)
        self._note_lost_process()

    def close(self) -> None:
        """End the MPC's child process, if any (a solve in flight is dropped)."""
        self.mpc_runner.close()

    def _take_plan(self, res: MpcResult, ms: float) -> None:
        self.stats.mpc_ms = ms
        self.stats.mpc_status = str(res.status)
        if np.all(np.isfinite(res.q)):
            self.plan = res

    def _drop_mpc(self, keep: bool = False) -> None:
        """Wait for a solve in flight and discard it (``keep``: take its plan instead)."""
        for plan in self.mpc_runner.drop(keep):
            self._take_plan(*plan)
        self._note_lost_process()

    def _policy_tick(self) -> None:
        d = self.data
        t0 = time.perf_counter()
        R_wb = d.xmat[self.base_body].reshape(3, 3)
        if self.plan is not None:
            pred = self.stack.predictor.predict(self.plan, R_wb, self.time)
        else:
            pred = np.zeros((N_HORIZONS, 6))
        if self.push is not None:
            pred = pred + self.push.predicted_b(self.time, R_wb)
        # the held contact, as the wrist reads it, at every horizon (a load the predictor's
        # model already carries is not added twice)
        if self.interaction_aware and self.stack.predictor.payload_kg == 0.0:
            pred = pred + self.task.grasp.held_wrench_b(d, self.base_body)
        self.wrench_pred_b = pred
        self.stats.wrench_ms = 1e3 * (time.perf_counter() - t0)
        if self.manual_command is not None:
            cmd = self.manual_command
        elif self.mpc_drives_base and self.plan is not None:
            cmd = np.asarray(self.plan.base_cmd_at(self.time), dtype=float)
        else:
            cmd = np.zeros(3)
        # Slew-rate limit, a safety net: the MPC's command is a state whose rate it bounds
        # below this (MpcConfig.cmd_acc_max), so only a manual command or a hand-over
        # between sources is shaped here.
        step = COMMAND_SLEW * self.model.opt.timestep * self.decimation
        cmd = self.command + np.clip(cmd - self.command, -step, step)
        self.command = cmd
        t0 = time.perf_counter()
        if self.policy is not None:  # (the stance PD runs at every physics step: ``step``)
            shown = np.where(self.occlusion[:, None], np.nan, pred)  # NaN rows: occluded
            ext = self.wrench_meas_b + self.external_wrench_b()  # what the teacher's env reports
            self.loco.step(
                d,
                LocomotionInputs(
                    cmd, shown, occlusion=self.occlusion.copy(), external_wrench_b=ext
                ),
            )
        self.wrench_decoded_b = None if self.policy is None else self.loco.decoded_wrench_b
        self.stats.policy_ms = 1e3 * (time.perf_counter() - t0)

    def step(self, n: int = 1) -> None:
        m, d = self.model, self.data
        for _ in range(n):
            if self._substep % self.mpc_every == 0:
                self._mpc_tick()
            if self._substep % self.decimation == 0:
                self._reproject()
                self._policy_tick()
            self._substep += 1
            if self.policy is None:
                self.loco.stand(d)
            if self.plan is not None:
                self.arm_ctrl.apply(d, self.plan, self.time)
            else:
                self.hold.apply(d)
                self.arm_ctrl.last_correction = None
            d.xfrc_applied[self.base_body] = 0.0
            if self.push is not None:
                b = self.base_body
                d.xfrc_applied[b] = self.push.xfrc(self.time, d.xpos[b], d.xipos[b])
                if self.push.over(self.time):
                    self.push = None
            t0 = time.perf_counter()
            mujoco.mj_step(m, d)
            self.stats.physics_ms = 1e3 * (time.perf_counter() - t0)
            self.time += m.opt.timestep
            self._physics_steps += 1
            if self.task.update(d):  # the grasp broke: its force went over the limit
                self._event("grasp broke", {"force_N": self.task.grasp.broke_at_n})
            # MuJoCo resets the data itself when qpos/qvel/qacc blow up (a BADQ* warning):
            # the state stays finite, so the warning counters are what shows it
            if not np.all(np.isfinite(d.qpos)) or any(d.warning[w].number for w in _UNSTABLE):
                self.diverged = True
                self._count_fall()
                break
            if self._substep % self.decimation == 0:
                self._count_fall()

    def _count_fall(self) -> None:
        """Log a fall (time and event) when the robot goes down (``FallWatch``): the
        training env's tilt and height terminations, at the thresholds of the policy's
        recorded config (the default config without a policy), or a diverged simulation."""
        tilt = self.tilt_deg
        p, _ = self.base_frame()
        ground = 0.0 if self.terrain is None else float(self.terrain.height_at(p[None, 0:2])[0])
        cfg, s = self.loco.cfg, self.loco.state(self.data)
        down = (
            self.diverged
            or bool(tilted(s, cfg.termination_tilt_deg)[0])
            or bool(too_low(s, self.loco.terrain, cfg.termination_height)[0])
        )
        if self.fall_watch.update(self.time, down, tilt):
            self._event("fall", {"tilt_deg": round(tilt, 1), "height_m": round(p[2] - ground, 3)})
