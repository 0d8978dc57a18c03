"""The trained locomotion policy driving one full ALMA ``MjData`` (arm attached), at 50 Hz.

It computes the policy's observation groups with the *same* term functions as the
training env (``lab.envs.locomotion.observations``), from a ``LocoState`` of the single
simulation, with the wrench prediction supplied by the caller (the MPC's, or zeros), and
writes the leg PD targets produced by the trajectory generator + residuals. Privileged
groups are filled from what the simulator knows (the teacher needs them).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np
import torch
from tensordict import TensorDict

from lab.envs.locomotion.config import LocomotionEnvConfig, make_env_config
from lab.envs.locomotion.gait import NOMINAL_Q, TrajectoryGenerator, swing_height
from lab.envs.locomotion.observations import (
    FlatGround,
    HeightLookup,
    TermInputs,
    compute_group,
    scan_offsets,
)
from lab.envs.locomotion.state import LocoState, ModelIndex, state_from_arrays
from lab.robot.conventions import JointLayout
from lab.robot.description import RobotDescription
from lab.wrench import N_HORIZONS, wrench_world_to_base


@dataclass
class LocomotionInputs:
    """What the caller provides every policy step."""

    command: np.ndarray  # (3,) v_x, v_y (base heading frame), w_z
    wrench_pred_b: np.ndarray  # (5, 6) predicted wrench on the base, base frame, N / Nm
    # horizons whose prediction the policy does not see (paper Sec. IV-H): their inputs
    # are replaced by samples of the policy normaliser's running mean and variance
    occlusion: np.ndarray = field(default_factory=lambda: np.zeros(5, dtype=bool))
    # (6,) the true external wrench on the base (base frame, about the base origin) for the
    # teacher's privileged "external_wrench" term, as the training env reports the wrench
    # it applies. The full ALMA model feels its arm through the joint, not through
    # xfrc_applied, so the caller passes the measured arm mount wrench (+ pushes); None
    # reads xfrc_applied on the base (the bare robot, where everything external is there).
    external_wrench_b: np.ndarray | None = None


class LocomotionController:
    """Policy + trajectory generator for one simulation. ``policy`` maps a TensorDict of
    observation groups (batch 1) to a (1, 16) action tensor (e.g. ``LoadedPolicy``)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        desc: RobotDescription,
        policy,
        terrain: HeightLookup | None = None,
        env_cfg: LocomotionEnvConfig | None = None,
    ):
        self.cfg = env_cfg or make_env_config(play=True)
        self.model, self.policy = model, policy
        self.idx = ModelIndex.of(model, JointLayout.of(desc))
        self.tg = TrajectoryGenerator(self.cfg.gait, self.idx.geometry, 1)
        self.terrain = terrain if terrain is not None else FlatGround()
        self.scan = scan_offsets(
            self.cfg.observations.scan_radii, self.cfg.observations.scan_points
        )
        self.rng = np.random.default_rng(0)
        self.dt = self.cfg.policy_dt
        self.reset()

    def reset(self) -> None:
        """Forget the action history and restart the gait (and any recurrent state)."""
        self.action = np.zeros((1, 16))
        self.prev_action = np.zeros((1, 16))
        self.prev_prev_action = np.zeros((1, 16))
        self.tg.reset(np.array([0]), np.zeros(1))
        reset = getattr(self.policy, "reset", None)
        if callable(reset):
            reset()

    def set_policy(self, policy) -> None:
        self.policy = policy
        self.reset()

    def state(self, data: mujoco.MjData) -> LocoState:
        return state_from_arrays(
            self.idx,
            data.qpos[None],
            data.qvel[None],
            data.actuator_force[None],
            data.cfrc_ext[None],
            data.xfrc_applied[None],
        )

    def term_inputs(self, data: mujoco.MjData, inp: LocomotionInputs) -> TermInputs:
        s = self.state(data)
        pred = np.asarray(inp.wrench_pred_b, dtype=float).reshape(1, N_HORIZONS, 6).copy()
        pred = np.where(np.isfinite(pred), pred, 0.0)
        if inp.external_wrench_b is not None:
            ext_b = np.asarray(inp.external_wrench_b, dtype=float).reshape(1, 6)
            ext_b = np.where(np.isfinite(ext_b), ext_b, 0.0)
        else:
            ext_b = wrench_world_to_base(s.R_wb, data.xfrc_applied[self.idx.base_body][None])
        return TermInputs(
            state=s,
            command=np.asarray(inp.command, dtype=float).reshape(1, 3),
            action=self.action,
            prev_action=self.prev_action,
            prev_prev_action=self.prev_prev_action,
            phase=self.tg.phase,
            frequency=self.tg.frequency,
            swing_height=swing_height(self.tg.phase, self.cfg.gait.apex_height),
            wrench_pred_b=pred,
            wrench_pred_noisy_b=pred,
            external_wrench_b=ext_b,
            unobserved_coeffs=np.zeros((1, 6)),
            friction=np.ones(1),
            payload=np.zeros((1, 4)),
            motor_strength=np.ones(1),
            terrain=self.terrain,
            scan_offsets=self.scan,
            rng=self.rng,
        )

    def observations(self, data: mujoco.MjData, inp: LocomotionInputs) -> TensorDict:
        ti = self.term_inputs(data, inp)
        groups = {
            g: torch.from_numpy(compute_group(ti, terms))
            for g, terms in self.cfg.observations.groups.items()
        }
        occluded = np.flatnonzero(np.asarray(inp.occlusion, dtype=bool).reshape(-1)[:5])
        stats_of = getattr(self.policy, "group_stats", None)
        if occluded.size and callable(stats_of):
            for g in ("wrench", "wrench_noisy"):
                stats = stats_of(g)
                if not isinstance(stats, tuple):
                    continue
                mean, std = stats
                cols = np.concatenate([np.arange(6 * k, 6 * k + 6) for k in occluded])
                noise = torch.from_numpy(self.rng.standard_normal(cols.size).astype(np.float32))
                groups[g][0, cols] = mean[cols] + std[cols] * noise
        return TensorDict(groups, batch_size=[1])

    def step(self, data: mujoco.MjData, inp: LocomotionInputs) -> np.ndarray:
        """One policy step: observe, act, advance the gait, write leg targets into
        ``data.ctrl``; returns the action (16,)."""
        obs = self.observations(data, inp)
        with torch.no_grad():
            a = self.policy(obs).detach().cpu().numpy().astype(np.float64)
        if a.shape != (1, 16) or not np.all(np.isfinite(a)):
            a = np.zeros((1, 16))  # a broken policy output never reaches the motors
        self.prev_prev_action[:] = self.prev_action
        self.prev_action[:] = self.action
        self.action[:] = np.clip(a, -self.cfg.gait.action_clip, self.cfg.gait.action_clip)
        q_target = self.tg.step(self.action, self.dt)
        data.ctrl[self.idx.leg_actuators] = q_target[0]
        return self.action[0].copy()

    def stand(self, data: mujoco.MjData) -> None:
        """No policy: hold the nominal stance with the joint PD."""
        data.ctrl[self.idx.leg_actuators] = NOMINAL_Q
