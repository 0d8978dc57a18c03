"""Vectorised locomotion environment: bare ANYmal C under the wrench sequence generator.

``LocomotionEnv`` implements ``rsl_rl.env.VecEnv`` (rsl-rl-lib 5.5.1). N simulations of one
MuJoCo model run in a ``mujoco.batch.Batch`` (C threads, bit-identical to N MjData).
Per policy step (50 Hz, 4 physics steps of 5 ms):

1. the action (4 frequency offsets + 12 residuals, Lee 2020) goes through the foot
   trajectory generator and analytic IK into the leg PD targets;
2. the generator's observed wrench w(t) plus the unobserved disturbance (from the base
   accelerations of the last step) is applied at the base's geometric centre, converted
   to MuJoCo's COM-based ``xfrc_applied``;
3. physics; state, rewards, terminations (base contact, tilt, height) and time-outs;
4. the generator advances; finished envs are reset (terrain curriculum, commands,
   randomisation, generator); observations are computed, so the wrench prediction at
   t+0 in them is exactly the observed wrench applied during the next step.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import mujoco
import mujoco.batch
import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from lab.envs.locomotion import rewards as R
from lab.envs.locomotion.commands import CommandStream
from lab.envs.locomotion.config import LocomotionEnvConfig
from lab.envs.locomotion.gait import NOMINAL_Q, TrajectoryGenerator, swing_height
from lab.envs.locomotion.observations import (
    FlatGround,
    HeightLookup,
    TermInputs,
    compute_group,
    group_layout,
    scan_offsets,
)
from lab.envs.locomotion.pushes import StepPushes
from lab.envs.locomotion.state import ModelIndex, state_from_arrays
from lab.envs.locomotion.terminations import terminated
from lab.robot import build_alma
from lab.robot import constants as C
from lab.robot.conventions import JointLayout, base_pose_mj, set_base_pose_mj
from lab.robot.mujoco_model import SimOptions, build_mujoco, stand_qpos
from lab.wrench import (
    WrenchGeneratorConfig,
    WrenchSequenceGenerator,
    wrench_to_com,
    wrench_world_to_base,
)

ACC_FILTER_ALPHA = 0.02 / (0.04 + 0.02)  # EMA weight for a 40 ms time constant at 50 Hz


def _physics(cfg: LocomotionEnvConfig, model: mujoco.MjModel) -> Any:
    """The env's ``cfg.num_envs`` simulations of ``model`` on ``cfg.backend``."""
    if cfg.backend == "mujoco":
        return mujoco.batch.Batch(model, cfg.num_envs, nthread=cfg.num_threads)
    if cfg.backend == "warp":
        from lab.envs.locomotion.warp_batch import WarpBatch

        return WarpBatch(model, cfg.num_envs, device="cpu")
    raise ValueError(f"backend must be 'mujoco' or 'warp', got {cfg.backend!r}")


class LocomotionEnv(VecEnv):
    """See the module docstring. ``cfg`` is a ``LocomotionEnvConfig``."""

    cfg: LocomotionEnvConfig
    terrain: HeightLookup

    def __init__(self, cfg: LocomotionEnvConfig, device: str = "cpu"):
        self.cfg = cfg
        self.device = device
        self.num_envs = cfg.num_envs
        self.num_actions = 16
        self.max_episode_length = cfg.max_episode_length
        self.dt = cfg.policy_dt
        n = cfg.num_envs
        self.rng = np.random.default_rng(cfg.seed)

        # -- terrain and model ---------------------------------------------------------
        self.desc = build_alma(cfg.arm)
        if cfg.terrain.mode == "plane":
            self.grid = None
            self.terrain = FlatGround()
            terrain_mjcf = None
        elif cfg.terrain.mode == "grid":
            from lab.terrain import TerrainGrid

            t = cfg.terrain
            self.grid = TerrainGrid(
                kinds=t.kinds,
                num_rows=t.num_rows,
                seed=t.seed,
                tile_size_xy=(t.tile_size, t.tile_size),
                resolution=t.resolution,
                border=t.border,
                difficulty_range=t.difficulty_range,
            )
            self.terrain = self.grid.heightfield
            terrain_mjcf = self.grid.heightfield
        else:
            raise ValueError(f"terrain.mode must be 'grid' or 'plane', got {cfg.terrain.mode!r}")
        opts = SimOptions(timestep=cfg.physics_dt, floor_friction=0.1)
        self.model = build_mujoco(self.desc, terrain_mjcf, opts)
        self.layout = JointLayout.of(self.desc)
        self.idx = ModelIndex.of(self.model, self.layout)
        self.batch = _physics(cfg, self.model)
        self._qpos = self.batch.bind("qpos")
        self._qvel = self.batch.bind("qvel")
        self._ctrl = self.batch.bind("ctrl")
        self._xfrc = self.batch.bind("xfrc_applied")
        self._act_force = self.batch.bind("actuator_force")
        self._cfrc_ext = self.batch.bind("cfrc_ext")
        self._xipos = self.batch.bind("xipos")
        self._q_stand = stand_qpos(self.desc)

        # -- randomisation (per-simulation model fields) -----------------------------
        rz = cfg.randomization
        self._friction = self.batch.expand("geom_friction")
        self._mass = self.batch.expand("body_mass")
        self._ipos = self.batch.expand("body_ipos")
        self._inertia = self.batch.expand("body_inertia")
        self._gain = self.batch.expand("actuator_gainprm")
        self._bias = self.batch.expand("actuator_biasprm")
        self._mass0 = float(self.model.body_mass[self.idx.base_body])
        self._ipos0 = self.model.body_ipos[self.idx.base_body].copy()
        self._inertia0 = self.model.body_inertia[self.idx.base_body].copy()
        # base-frame axis j's share of principal axis i: the squared entries of the
        # rotation from the inertial (principal) frame to the base frame
        R_ib = np.zeros(9)
        mujoco.mju_quat2Mat(R_ib, self.model.body_iquat[self.idx.base_body])
        self._inertia_share = R_ib.reshape(3, 3).T ** 2
        self.friction = np.ones(n)
        self.payload = np.zeros((n, 4))
        self.motor_strength = np.ones(n)
        self._rz = rz

        # -- gait, generator, commands -----------------------------------------------
        self.tg = TrajectoryGenerator(cfg.gait, self.idx.geometry, n)
        wcfg = WrenchGeneratorConfig()
        scale = cfg.wrench.scale
        wcfg = dataclasses.replace(
            wcfg,
            w_min=tuple(scale * v for v in wcfg.w_min),
            w_max=tuple(scale * v for v in wcfg.w_max),
            dt=self.dt,
            observed_enabled=cfg.wrench.observed,
            unobserved_enabled=cfg.wrench.unobserved,
        )
        self.wrench_cfg = wcfg
        self.gen = WrenchSequenceGenerator(wcfg, n, np.random.default_rng(self.rng.integers(2**63)))
        self._wrench_half_range = 0.5 * (np.array(wcfg.w_max) - np.array(wcfg.w_min))
        self.wrench_scale = np.ones(n)  # per-episode factor (WrenchConfig.episode_scale)
        # per robot: upper end of episode_scale reached by the wrench curriculum
        # (WrenchConfig.curriculum; 1.0: the full range)
        self.wrench_level = np.full(
            n, cfg.wrench.curriculum_start if cfg.wrench.curriculum else 1.0
        )
        # Experiments replace the generator's observed part by a scripted wrench; see
        # ``set_scripted_wrench``.
        self._script: Callable[[np.ndarray], np.ndarray] | None = None
        self._script_mode = "announced"
        # (its stream is drawn only when pushes are on: older configs keep their streams)
        w = cfg.wrench
        push_rng = np.random.default_rng(self.rng.integers(2**63) if w.step_pushes > 0 else 0)
        self.pushes = StepPushes(n, w.step_pushes, w.step_push_force, w.step_push_duration,
                                 w.step_push_lead, push_rng)  # fmt: skip
        self.commands = CommandStream(cfg.commands, n, self.dt, self.rng)

        # -- buffers ---------------------------------------------------------------------
        self.action = np.zeros((n, 16))
        self.prev_action = np.zeros((n, 16))
        self.prev_prev_action = np.zeros((n, 16))
        self.prev_qd = np.zeros((n, 12))
        self.prev_foot_pos = np.zeros((n, 4, 3))
        self.prev_lin_vel_w = np.zeros((n, 3))
        self.prev_ang_vel_w = np.zeros((n, 3))
        self.lin_acc_w = np.zeros((n, 3))
        self.ang_acc_w = np.zeros((n, 3))
        self.external_wrench_w = np.zeros((n, 6))
        self.episode_length_buf = torch.zeros(n, dtype=torch.long)
        self._episode_len = np.zeros(n, dtype=np.int64)
        self.level = np.zeros(n, dtype=np.int64)
        self.column = np.arange(n) % (self.grid.num_cols if self.grid else 1)
        self.spawn_xy = np.zeros((n, 2))
        self._episode_sums = {k: np.zeros(n) for k in R.TERMS}
        self._tracking_sum = np.zeros(n)
        self._scan_offsets = scan_offsets(cfg.observations.scan_radii, cfg.observations.scan_points)
        self._noise = {}
        if rz.enabled:
            self._noise = {
                "lin_vel": rz.noise_lin_vel,
                "ang_vel": rz.noise_ang_vel,
                "gravity": rz.noise_gravity,
                "joint_pos": rz.noise_joint_pos,
                "joint_vel": rz.noise_joint_vel,
            }
        self._scan_noise = rz.scan_noise
        if cfg.terrain.curriculum and self.grid is not None:
            top = min(cfg.terrain.max_init_level, self.grid.num_rows - 1)
            self.level = self.rng.integers(0, top + 1, size=n)
        elif self.grid is not None:
            self.level = self.rng.integers(0, self.grid.num_rows, size=n)
        self._reset_envs(np.arange(n))
        self._obs = self._compute_observations()

    # ------------------------------------------------------------------------------------
    # VecEnv API
    # ------------------------------------------------------------------------------------
    def get_observations(self) -> TensorDict:
        return self._obs

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        a = actions.detach().cpu().numpy().astype(np.float64)
        if not np.all(np.isfinite(a)):
            raise ValueError("non-finite actions")
        self.prev_prev_action[:] = self.prev_action
        self.prev_action[:] = self.action
        self.action[:] = np.clip(a, -self.cfg.gait.action_clip, self.cfg.gait.action_clip)
        self._ctrl[:, self.idx.leg_actuators] = self.tg.step(self.action, self.dt)
        self._apply_wrench()
        self.prev_qd[:] = self._qvel[:, self.layout.leg_v]
        self.batch.step(nstep=self.cfg.decimation)

        state = self._state()
        lin_vel_w = state.lin_vel_w
        ang_vel_w = np.einsum("nij,nj->ni", state.R_wb, state.ang_vel_b)
        # Base accelerations for the unobserved disturbance: finite differences over the
        # policy step, low-passed (tau 40 ms) and clipped, since foot impacts make them spiky.
        a = ACC_FILTER_ALPHA
        lin_acc = np.clip((lin_vel_w - self.prev_lin_vel_w) / self.dt, -20.0, 20.0)
        ang_acc = np.clip((ang_vel_w - self.prev_ang_vel_w) / self.dt, -50.0, 50.0)
        self.lin_acc_w = a * lin_acc + (1.0 - a) * self.lin_acc_w
        self.ang_acc_w = a * ang_acc + (1.0 - a) * self.ang_acc_w
        self.prev_lin_vel_w, self.prev_ang_vel_w = lin_vel_w, ang_vel_w
        foot_vel = (state.foot_pos_w - self.prev_foot_pos) / self.dt
        self.prev_foot_pos = state.foot_pos_w.copy()

        self._episode_len += 1
        terminated = self._terminated(state)
        time_out = self._episode_len >= self.max_episode_length
        if self.grid is not None:
            (x0, x1), (y0, y1) = self.grid.heightfield.bounds_xy
            x, y = state.base_pos_w[:, 0], state.base_pos_w[:, 1]
            outside = (x < x0 + 1.0) | (x > x1 - 1.0) | (y < y0 + 1.0) | (y > y1 - 1.0)
            time_out |= outside & ~terminated
        inp = self._term_inputs(state)
        rew_in = R.RewardInputs(inp, self.prev_qd, foot_vel, terminated, self.dt)
        w = dataclasses.asdict(self.cfg.rewards)
        reward = np.zeros(self.num_envs)
        for name, fn in R.TERMS.items():
            if w[name] != 0.0 and name != "termination":
                value = w[name] * fn(rew_in) * self.dt
                reward += value
                self._episode_sums[name] += value
        if self.cfg.rewards.only_positive:
            reward = np.maximum(reward, 0.0)
        value = w["termination"] * R.termination(rew_in) * self.dt
        reward += value
        self._episode_sums["termination"] += value
        self._tracking_sum += R.lin_vel_tracking(rew_in)

        dones = terminated | time_out
        extras: dict[str, Any] = {"time_outs": torch.from_numpy(time_out.copy())}
        done_ids = np.flatnonzero(dones)
        self.gen.step()
        self.pushes.step(self.time, self.dt, self.wrench_level)
        self.commands.step()
        if done_ids.size:
            extras["log"] = self._episode_log(done_ids, terminated)
            self._update_curriculum(done_ids, terminated)
            self._reset_envs(done_ids)
        self.episode_length_buf = torch.from_numpy(self._episode_len.copy())
        self._obs = self._compute_observations()
        rew = torch.from_numpy(reward.astype(np.float32))
        return self._obs, rew, torch.from_numpy(dones.copy()), extras

    @property
    def command(self) -> np.ndarray:
        """(N, 3) base velocity command (v_x, v_y in the base frame, w_z); writable in place."""
        return self.commands.command

    @property
    def time(self) -> np.ndarray:
        """(N,) time since each env's episode start (s)."""
        return self._episode_len * self.dt

    def set_scripted_wrench(
        self, fn: Callable[[np.ndarray], np.ndarray] | None, mode: str = "announced"
    ) -> None:
        """Replace the generator's observed wrench by ``fn(t) -> (N, 6)`` (world frame, at the
        base origin) of the episode time t (N,). ``mode``: "announced" (the predictions show
        fn(t + h)), "reactive" (every horizon shows the current fn(t)), "hidden" (the
        wrench observation reads zero). None restores the generator."""
        if mode not in ("announced", "reactive", "hidden"):
            raise ValueError(f"mode must be announced, reactive or hidden; got {mode!r}")
        self._script, self._script_mode = fn, mode
        self._obs = self._compute_observations()

    # ------------------------------------------------------------------------------------
    # internals
    # ------------------------------------------------------------------------------------
    def _state(self):
        return state_from_arrays(
            self.idx, self._qpos, self._qvel, self._act_force, self._cfrc_ext, self._xfrc
        )

    def _apply_wrench(self) -> None:
        state_R = self._state_R()
        unobs = self.gen.unobserved_world(state_R, self.lin_acc_w, self.ang_acc_w)
        if self._script is not None:
            observed = self._script(self.time)
        else:
            observed = self.wrench_scale[:, None] * self.gen.observed_world
            observed = observed + self.pushes.wrench_world(self.time)
        total = observed + unobs
        self.external_wrench_w = total
        base = self.idx.base_body
        point = base_pose_mj(self._qpos)[0]
        # xipos is one substep behind; the COM from the current pose is exact
        com = point + np.einsum("nij,nj->ni", state_R, self._ipos[:, base])
        self._xfrc[:, base, :] = wrench_to_com(total, point, com)

    def _state_R(self) -> np.ndarray:
        return base_pose_mj(self._qpos)[1]

    def _terminated(self, s) -> np.ndarray:
        cfg = self.cfg
        return terminated(s, self._qpos, self.terrain, cfg.termination_tilt_deg,
                          cfg.termination_height)  # fmt: skip

    def _term_inputs(self, state) -> TermInputs:
        if self._script is not None:
            h = np.asarray(self.wrench_cfg.horizons)
            pred_w = np.stack([self._script(self.time + hk) for hk in h], axis=1)
            if self._script_mode == "reactive":  # only the current wrench is known
                pred_w[:, 1:] = pred_w[:, :1]
            elif self._script_mode == "hidden":
                pred_w[:] = 0.0
        else:
            pred_w = self.wrench_scale[:, None, None] * self.gen.predictions_world()
            if self.pushes.rate > 0.0:
                t = self.time
                push = [self.pushes.wrench_world(t + hk) for hk in self.wrench_cfg.horizons]
                pred_w = pred_w + np.stack(push, axis=1)
        pred_b = wrench_world_to_base(state.R_wb, pred_w)
        noisy = pred_b
        if self._rz.enabled and self._rz.wrench_noise_rel > 0.0:
            amp = self._rz.wrench_noise_rel * self._wrench_half_range
            noisy = pred_b + self.rng.normal(size=pred_b.shape) * amp
        noise = dict(self._noise)
        if self._rz.enabled:
            noise["scan"] = self._scan_noise
        ext_b = wrench_world_to_base(state.R_wb, self.external_wrench_w)
        coeffs = np.concatenate([self.gen.force_coeff, self.gen.torque_coeff], axis=-1)
        return TermInputs(
            state=state,
            command=self.command,
            action=self.action,
            prev_action=self.prev_action,
            prev_prev_action=self.prev_prev_action,
            phase=self.tg.phase,
            frequency=self.tg.frequency,
            swing_height=swing_height(self.tg.phase, self.cfg.gait.apex_height),
            wrench_pred_b=pred_b,
            wrench_pred_noisy_b=noisy,
            external_wrench_b=ext_b,
            unobserved_coeffs=coeffs,
            friction=self.friction,
            payload=self.payload,
            motor_strength=self.motor_strength,
            terrain=self.terrain,
            scan_offsets=self._scan_offsets,
            rng=self.rng,
            noise=noise,
        )

    def _compute_observations(self) -> TensorDict:
        inp = self._term_inputs(self._state())
        self._last_inputs = inp
        groups = {
            name: torch.from_numpy(compute_group(inp, terms))
            for name, terms in self.cfg.observations.groups.items()
        }
        return TensorDict(groups, batch_size=[self.num_envs])

    def observation_layout(self) -> dict[str, list[tuple[str, int]]]:
        """Group -> [(term, width)], recorded with every checkpoint."""
        inp = self._term_inputs(self._state())
        return {g: group_layout(inp, t) for g, t in self.cfg.observations.groups.items()}

    def _promotions(self, ids: np.ndarray, terminated: np.ndarray) -> tuple[np.ndarray, ...]:
        """(up, down) of finished robots ``ids``: up when the episode ran its full length
        tracking the command, down when it fell."""
        steps = np.maximum(self._episode_len[ids], 1)
        tracking = self._tracking_sum[ids] / steps
        survived = ~terminated[ids] & (self._episode_len[ids] >= self.max_episode_length)
        return survived & (tracking > 0.5), terminated[ids]  # standing still scores ~0.2

    def _update_curriculum(self, ids: np.ndarray, terminated: np.ndarray) -> None:
        up, down = self._promotions(ids, terminated)
        w = self.cfg.wrench
        if w.curriculum:
            step = w.curriculum_step * (up.astype(float) - down.astype(float))
            self.wrench_level[ids] = np.clip(self.wrench_level[ids] + step, w.curriculum_start, 1.0)
        if self.grid is None or not self.cfg.terrain.curriculum:
            return
        lvl = self.level[ids] + up.astype(int) - down.astype(int)
        top = self.grid.num_rows
        # robots that solved the hardest level go to a random one (legged_gym's habit)
        lvl = np.where(lvl >= top, self.rng.integers(0, top, size=ids.size), lvl)
        self.level[ids] = np.clip(lvl, 0, top - 1)

    def _episode_log(self, ids: np.ndarray, terminated: np.ndarray) -> dict[str, float]:
        steps = np.maximum(self._episode_len[ids], 1)
        log = {
            f"/episode_reward/{k}": float(np.mean(v[ids] / (steps * self.dt)))
            for k, v in self._episode_sums.items()
        }
        log["/episode/terminated_frac"] = float(np.mean(terminated[ids]))
        log["/episode/length_s"] = float(np.mean(steps * self.dt))
        log["/curriculum/mean_level"] = float(np.mean(self.level))
        log["/curriculum/wrench_level"] = float(np.mean(self.wrench_level))
        return log

    def _reset_envs(self, ids: np.ndarray) -> None:
        n = ids.size
        rz = self._rz
        # physics state
        self.batch.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE)
        q = np.tile(self._q_stand, (n, 1))
        det = self.cfg.deterministic_spawn
        yaw = np.zeros(n) if det else self.rng.uniform(-np.pi, np.pi, n)
        q[:, self.layout.leg_q] = NOMINAL_Q + (
            0.0 if det else self.rng.uniform(-0.05, 0.05, (n, 12))
        )
        jitter = np.zeros((n, 2)) if det else self.rng.uniform(-0.3, 0.3, (n, 2))
        if self.grid is not None:
            origins = self.grid.tile_origins()
            xy = origins[self.level[ids], self.column[ids], 0:2] + jitter
        else:
            xy = jitter if det else self.rng.uniform(-1.0, 1.0, (n, 2))
        z = C.SPAWN_BASE_HEIGHT + self.terrain.height_at(xy)
        set_base_pose_mj(q, np.concatenate([xy, z[:, None]], axis=-1), yaw)
        self.spawn_xy[ids] = xy
        self._qpos[ids] = q
        self._qvel[ids] = 0.0
        self._ctrl[ids] = 0.0
        self._ctrl[np.ix_(ids, self.idx.leg_actuators)] = NOMINAL_Q
        self._xfrc[ids] = 0.0
        # randomisation
        if rz.enabled:
            fr = self.rng.uniform(*rz.friction, n)
            pm = self.rng.uniform(*rz.payload_kg, n)
            com = self.rng.uniform(-rz.com_offset, rz.com_offset, (n, 3))
            ms = self.rng.uniform(*rz.motor_strength, n)
            added = np.zeros((n, 3))
            if any(x > 0.0 for x in rz.base_inertia_add):  # no draw: the streams stay as before
                added = self.rng.uniform(0.0, 1.0, (n, 3)) * np.asarray(rz.base_inertia_add)
        else:
            fr, pm, com, ms = np.ones(n), np.zeros(n), np.zeros((n, 3)), np.ones(n)
            added = np.zeros((n, 3))
        self.friction[ids], self.motor_strength[ids] = fr, ms
        self.payload[ids] = np.concatenate([pm[:, None], com], axis=-1)
        for g in self.idx.foot_geoms:
            self._friction[ids, g, 0] = fr
        b = self.idx.base_body
        self._mass[ids, b] = self._mass0 + pm
        self._ipos[ids, b] = self._ipos0 + com
        self._inertia[ids, b] = self._inertia0 + added @ self._inertia_share.T
        a0 = self.idx.leg_actuators[0]
        kp, kd = self.model.actuator_gainprm[a0, 0], -self.model.actuator_biasprm[a0, 2]
        for a in self.idx.leg_actuators:
            self._gain[ids, a, 0] = kp * ms
            self._bias[ids, a, 1] = -kp * ms
            self._bias[ids, a, 2] = -kd * ms
        self.batch.forward(ids)
        # controllers and generator
        self.tg.reset(ids, np.zeros(n) if det else self.rng.uniform(-np.pi, np.pi, n))
        self.gen.reset(ids)
        self.pushes.reset(ids)
        lo, hi = self.cfg.wrench.episode_scale
        self.wrench_scale[ids] = self.rng.uniform(lo, np.maximum(lo, hi * self.wrench_level[ids]))
        self.commands.reset(ids)
        self.action[ids] = 0.0
        self.prev_action[ids] = 0.0
        self.prev_prev_action[ids] = 0.0
        self._episode_len[ids] = 0
        self._tracking_sum[ids] = 0.0
        for v in self._episode_sums.values():
            v[ids] = 0.0
        self.prev_lin_vel_w[ids] = 0.0
        self.prev_ang_vel_w[ids] = 0.0
        self.lin_acc_w[ids] = 0.0
        self.ang_acc_w[ids] = 0.0
        s = state_from_arrays(
            self.idx,
            self._qpos[ids],
            self._qvel[ids],
            self._act_force[ids],
            self._cfrc_ext[ids],
            self._xfrc[ids],
        )
        self.prev_foot_pos[ids] = s.foot_pos_w
