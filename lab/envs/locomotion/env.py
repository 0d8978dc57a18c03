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

The env's state and terms are numpy arrays over the physics' buffers (``arrays="numpy"``,
the default), or torch tensors over the same memory (``arrays="torch"``: on the MuJoCo
Warp backend's device, CUDA included), computed by the same code (``lab.arrays``). Random
draws then come from a ``torch.Generator`` on that device, seeded from ``cfg.seed``.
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

from lab.arrays import (
    as_float,
    as_float32,
    copy,
    draw_integers,
    draw_normal,
    draw_uniform,
    flatnonzero,
    is_tensor,
    like,
    to_numpy,
    torch_generator,
    zeros,
)
from lab.envs.locomotion import rewards as R
from lab.envs.locomotion.commands import CommandStream
from lab.envs.locomotion.config import LocomotionEnvConfig
from lab.envs.locomotion.curriculum import promotions, terrain_levels, wrench_levels
from lab.envs.locomotion.gait import ACTION_DIM, NOMINAL_Q, TrajectoryGenerator, swing_height
from lab.envs.locomotion.observations import (
    HeightLookup,
    TermInputs,
    compute_group,
    group_layout,
    scan_offsets,
)
from lab.envs.locomotion.physics import make_physics, make_terrain, physics_array
from lab.envs.locomotion.pushes import StepPushes
from lab.envs.locomotion.randomization import ModelRandomization
from lab.envs.locomotion.state import ModelIndex, state_from_arrays
from lab.envs.locomotion.terminations import terminated
from lab.robot import build_alma
from lab.robot import constants as C
from lab.robot.conventions import JointLayout, base_pose_mj, set_base_pose_mj
from lab.robot.mujoco_model import SimOptions, build_mujoco, stand_qpos
from lab.wrench import (
    WrenchSequenceGenerator,
    wrench_to_com,
    wrench_world_to_base,
)

ACC_FILTER_ALPHA = 0.02 / (0.04 + 0.02)  # EMA weight for a 40 ms time constant at 50 Hz


def _tensor(x: Any) -> torch.Tensor:
    """A numpy array as a tensor over its memory; a tensor as it is."""
    return x if isinstance(x, torch.Tensor) else torch.from_numpy(x)


class LocomotionEnv(VecEnv):
    """See the module docstring. ``cfg`` is a ``LocomotionEnvConfig``."""

    cfg: LocomotionEnvConfig
    terrain: HeightLookup

    def __init__(self, cfg: LocomotionEnvConfig, device: str = "cpu"):
        self.cfg = cfg
        self.device = device
        self.num_envs = cfg.num_envs
        self.num_actions = ACTION_DIM
        self.max_episode_length = cfg.max_episode_length
        self.dt = cfg.policy_dt
        self.rng: Any = np.random.default_rng(cfg.seed)
        self._host_rng = self.rng  # seeds of the child streams
        if cfg.arrays == "torch":  # tensors' draws: a torch.Generator seeded from cfg.seed
            self._host_rng = np.random.default_rng(cfg.seed)

        self._build_model()
        self._build_drivers()
        self._build_buffers()
        self._reset_envs(self._index)
        self._obs = self._compute_observations()

    def _build_model(self) -> None:
        """The terrain, the MuJoCo model, its simulations and their arrays, the model's
        randomisation."""
        cfg, n = self.cfg, self.cfg.num_envs
        self.desc = build_alma(cfg.arm)
        self.grid, self.terrain, terrain_mjcf = make_terrain(cfg.terrain)
        opts = SimOptions(timestep=cfg.physics_dt, floor_friction=0.1)
        self.model = build_mujoco(self.desc, terrain_mjcf, opts)
        self.layout = JointLayout.of(self.desc)
        self.idx = ModelIndex.of(self.model, self.layout)
        self.batch = make_physics(cfg, self.model)
        self._qpos = self._bind("qpos")
        self._qvel = self._bind("qvel")
        self._ctrl = self._bind("ctrl")
        self._xfrc = self._bind("xfrc_applied")
        self._act_force = self._bind("actuator_force")
        self._cfrc_ext = self._bind("cfrc_ext")
        self._xipos = self._bind("xipos")
        ref = self._qpos  # every array of the env: of its kind, dtype and device
        self._ref = ref
        if is_tensor(ref):  # rsl-rl hands the actions on env.device: the physics' device
            self.device = str(ref.device)
        # the index arrays the per-step code gathers with, where the arrays live (a numpy
        # index into a CUDA tensor would be copied to the device at every use)
        self._sidx = self.idx
        if is_tensor(ref):
            self._sidx = dataclasses.replace(
                self.idx,
                **{k: torch.as_tensor(getattr(self.idx, k), device=ref.device)
                   for k in ("shank_bodies", "collision_bodies", "leg_actuators")},
            )  # fmt: skip
        if is_tensor(ref):
            self.rng = torch_generator(self._host_rng, ref)
        self._q_stand = like(ref, stand_qpos(self.desc))

        self._rz = rz = cfg.randomization
        self.randomization = ModelRandomization(rz, self.model, self.idx, self._expand, ref, n)

    def _build_drivers(self) -> None:
        """What drives each robot: the foot trajectory generator, the wrench sequence
        generator (its ranges scaled by ``wrench.scale``), step pushes and the command
        stream. Their random streams are drawn from the env's in this order."""
        cfg, n, ref = self.cfg, self.cfg.num_envs, self._ref
        tensor_like = ref if is_tensor(ref) else None
        self.tg = TrajectoryGenerator(cfg.gait, self.idx.geometry, n, tensor_like=tensor_like)
        wcfg = cfg.wrench.generator_config(self.dt)
        self.wrench_cfg = wcfg
        gen_rng = np.random.default_rng(self._host_rng.integers(2**63))
        self.gen = WrenchSequenceGenerator(wcfg, n, gen_rng, tensor_like=tensor_like)
        self._wrench_half_range = like(ref, 0.5 * (np.array(wcfg.w_max) - np.array(wcfg.w_min)))
        self.wrench_scale = zeros(ref, (n,)) + 1.0  # per-episode factor (episode_scale)
        # per robot: upper end of episode_scale reached by the wrench curriculum
        # (WrenchConfig.curriculum; 1.0: the full range)
        self.wrench_level = zeros(ref, (n,)) + (
            cfg.wrench.curriculum_start if cfg.wrench.curriculum else 1.0
        )
        # experiments replace the generator's observed part (``set_scripted_wrench``)
        self._script: Callable[[Any], Any] | None = None
        self._script_mode = "announced"
        # (its stream is drawn only when pushes are on: older configs keep their streams)
        w = cfg.wrench
        push_seed = self._host_rng.integers(2**63) if w.step_pushes > 0 else 0
        push_rng: Any = np.random.default_rng(push_seed)
        if tensor_like is not None:
            push_rng = torch_generator(push_rng, ref)
        self.pushes = StepPushes(n, w.step_pushes, w.step_push_force, w.step_push_duration,
                                 w.step_push_lead, push_rng, tensor_like=tensor_like)  # fmt: skip
        self.commands = CommandStream(cfg.commands, n, self.dt, self.rng, tensor_like)

    def _build_buffers(self) -> None:
        """The per-robot state the env keeps between steps, and the terrain levels."""
        cfg, n, ref, rz = self.cfg, self.cfg.num_envs, self._ref, self._rz
        self.action = zeros(ref, (n, ACTION_DIM))
        self.prev_action = zeros(ref, (n, ACTION_DIM))
        self.prev_prev_action = zeros(ref, (n, ACTION_DIM))
        self.prev_qd = zeros(ref, (n, 12))
        self.prev_foot_pos = zeros(ref, (n, 4, 3))
        self.prev_lin_vel_w = zeros(ref, (n, 3))
        self.prev_ang_vel_w = zeros(ref, (n, 3))
        self.lin_acc_w = zeros(ref, (n, 3))
        self.ang_acc_w = zeros(ref, (n, 3))
        self.external_wrench_w = zeros(ref, (n, 6))
        self.episode_length_buf = torch.zeros(n, dtype=torch.long)
        self._index = torch.arange(n, device=ref.device) if is_tensor(ref) else np.arange(n)
        self._episode_len = self._index * 0  # (N,) int64
        self.level = self._index * 0
        self.column = self._index % (self.grid.num_cols if self.grid else 1)
        self.spawn_xy = zeros(ref, (n, 2))
        self._episode_sums = {k: zeros(ref, (n,)) for k in R.TERMS}
        self._tracking_sum = zeros(ref, (n,))
        self._scan_offsets = like(
            ref, scan_offsets(cfg.observations.scan_radii, cfg.observations.scan_points)
        )
        self._tile_origins = None if self.grid is None else like(ref, self.grid.tile_origins())
        self._noise = rz.observation_noise()
        self._scan_noise = rz.scan_noise
        if cfg.terrain.curriculum and self.grid is not None:
            top = min(cfg.terrain.max_init_level, self.grid.num_rows - 1)
            self.level = draw_integers(self.rng, 0, top + 1, (n,), ref)
        elif self.grid is not None:
            self.level = draw_integers(self.rng, 0, self.grid.num_rows, (n,), ref)

    def _bind(self, name: str) -> Any:
        """The physics' (N, ...) state array ``name``, as the env's kind of array."""
        return physics_array(self.batch, name, "bind", self.cfg.arrays)

    def _expand(self, name: str) -> Any:
        """The per-simulation model field ``name``, as the env's kind of array."""
        return physics_array(self.batch, name, "expand", self.cfg.arrays)

    def _batch_ids(self, ids: Any) -> Any:
        """Simulation indices as the physics takes them: MuJoCo Warp takes tensors (its
        device), ``mujoco.batch`` numpy."""
        return ids if hasattr(self.batch, "bind_tensor") else to_numpy(ids)

    # ------------------------------------------------------------------------------------
    # VecEnv API
    # ------------------------------------------------------------------------------------
    def get_observations(self) -> TensorDict:
        return self._obs

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        xp = self.xp
        if is_tensor(self._ref):
            a = actions.detach().to(device=self._ref.device, dtype=self._ref.dtype)
        else:
            a = actions.detach().cpu().numpy().astype(np.float64)
        if not bool(xp.all(xp.isfinite(a))):
            raise ValueError("non-finite actions")
        self.prev_prev_action[:] = self.prev_action
        self.prev_action[:] = self.action
        self.action[:] = xp.clip(a, -self.cfg.gait.action_clip, self.cfg.gait.action_clip)
        self._ctrl[:, self._sidx.leg_actuators] = self.tg.step(self.action, self.dt)
        self._apply_wrench()
        self.prev_qd[:] = self._qvel[:, self.layout.leg_v]
        self.batch.step(nstep=self.cfg.decimation)

        state = self._state()
        lin_vel_w = state.lin_vel_w
        ang_vel_w = xp.einsum("nij,nj->ni", state.R_wb, state.ang_vel_b)
        # Base accelerations for the unobserved disturbance: finite differences over the
        # policy step, low-passed (tau 40 ms) and clipped, since foot impacts make them spiky.
        a = ACC_FILTER_ALPHA
        lin_acc = xp.clip((lin_vel_w - self.prev_lin_vel_w) / self.dt, -20.0, 20.0)
        ang_acc = xp.clip((ang_vel_w - self.prev_ang_vel_w) / self.dt, -50.0, 50.0)
        self.lin_acc_w = a * lin_acc + (1.0 - a) * self.lin_acc_w
        self.ang_acc_w = a * ang_acc + (1.0 - a) * self.ang_acc_w
        self.prev_lin_vel_w, self.prev_ang_vel_w = lin_vel_w, ang_vel_w
        foot_vel = (state.foot_pos_w - self.prev_foot_pos) / self.dt
        self.prev_foot_pos = copy(state.foot_pos_w)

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
        reward = zeros(self._ref, (self.num_envs,))
        for name, fn in R.TERMS.items():
            if w[name] != 0.0 and name != "termination":
                value = w[name] * fn(rew_in) * self.dt
                reward += value
                self._episode_sums[name] += value
        if self.cfg.rewards.only_positive:
            reward = xp.clip(reward, 0.0, None)
        value = w["termination"] * R.termination(rew_in) * self.dt
        reward += value
        self._episode_sums["termination"] += value
        self._tracking_sum += R.lin_vel_tracking(rew_in)

        dones = terminated | time_out
        extras: dict[str, Any] = {"time_outs": _tensor(copy(time_out))}
        done_ids = flatnonzero(dones)
        self.gen.step()
        self.pushes.step(self.time, self.dt, self.wrench_level)
        self.commands.step()
        if done_ids.shape[0]:
            extras["log"] = self._episode_log(done_ids, terminated)
            self._update_curriculum(done_ids, terminated)
            self._reset_envs(done_ids)
        self.episode_length_buf = _tensor(copy(self._episode_len))
        self._obs = self._compute_observations()
        rew = _tensor(as_float32(reward))
        return self._obs, rew, _tensor(copy(dones)), extras

    @property
    def xp(self) -> Any:
        """The env's array module: ``numpy`` or ``torch`` (``cfg.arrays``)."""
        return torch if is_tensor(self._ref) else np

    @property
    def command(self) -> Any:
        """(N, 3) base velocity command (v_x, v_y in the base frame, w_z); writable in place."""
        return self.commands.command

    @property
    def time(self) -> Any:
        """(N,) time since each env's episode start (s)."""
        return as_float(self._episode_len, self._ref) * self.dt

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
            self._sidx, self._qpos, self._qvel, self._act_force, self._cfrc_ext, self._xfrc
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
        com = point + self.xp.einsum("nij,nj->ni", state_R, self.randomization.ipos[:, base])
        self._xfrc[:, base, :] = wrench_to_com(total, point, com)

    def _state_R(self) -> Any:
        return base_pose_mj(self._qpos)[1]

    def _terminated(self, s) -> Any:
        cfg = self.cfg
        return terminated(s, self._qpos, self.terrain, cfg.termination_tilt_deg,
                          cfg.termination_height)  # fmt: skip

    def _term_inputs(self, state) -> TermInputs:
        xp = self.xp
        if self._script is not None:
            h = self.wrench_cfg.horizons
            pred_w = xp.stack([self._script(self.time + hk) for hk in h], axis=1)
            if self._script_mode == "reactive":  # only the current wrench is known
                pred_w[:, 1:] = pred_w[:, :1]
            elif self._script_mode == "hidden":
                pred_w[:] = 0.0
        else:
            pred_w = self.wrench_scale[:, None, None] * self.gen.predictions_world()
            if self.pushes.rate > 0.0:
                t = self.time
                push = [self.pushes.wrench_world(t + hk) for hk in self.wrench_cfg.horizons]
                pred_w = pred_w + xp.stack(push, axis=1)
        pred_b = wrench_world_to_base(state.R_wb, pred_w)
        noisy = pred_b
        if self._rz.enabled and self._rz.wrench_noise_rel > 0.0:
            amp = self._rz.wrench_noise_rel * self._wrench_half_range
            noisy = pred_b + draw_normal(self.rng, tuple(pred_b.shape), self._ref) * amp
        noise = dict(self._noise)
        if self._rz.enabled:
            noise["scan"] = self._scan_noise
        ext_b = wrench_world_to_base(state.R_wb, self.external_wrench_w)
        coeffs = xp.concatenate([self.gen.force_coeff, self.gen.torque_coeff], axis=-1)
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
            friction=self.randomization.friction,
            payload=self.randomization.payload,
            motor_strength=self.randomization.motor_strength,
            terrain=self.terrain,
            scan_offsets=self._scan_offsets,
            rng=self.rng,
            noise=noise,
        )

    def _compute_observations(self) -> TensorDict:
        inp = self._term_inputs(self._state())
        self._last_inputs = inp
        groups = {
            name: _tensor(compute_group(inp, terms))
            for name, terms in self.cfg.observations.groups.items()
        }
        return TensorDict(groups, batch_size=[self.num_envs], device=self._ref_device())

    def _ref_device(self) -> Any:
        return self._ref.device if is_tensor(self._ref) else None

    def observation_layout(self) -> dict[str, list[tuple[str, int]]]:
        """Group -> [(term, width)], recorded with every checkpoint."""
        inp = self._term_inputs(self._state())
        return {g: group_layout(inp, t) for g, t in self.cfg.observations.groups.items()}

    def _update_curriculum(self, ids: Any, terminated: Any) -> None:
        steps = self.xp.clip(self._episode_len[ids], 1, None)
        up, down = promotions(self._tracking_sum[ids] / steps, self._episode_len[ids],
                              terminated[ids], self.max_episode_length)  # fmt: skip
        step = as_float(up, self._ref) - as_float(down, self._ref)
        w = self.cfg.wrench
        if w.curriculum:
            self.wrench_level[ids] = wrench_levels(self.wrench_level[ids], step, w)
        if self.grid is not None and self.cfg.terrain.curriculum:
            self.level[ids] = terrain_levels(self.level[ids], step, self.grid.num_rows, self.rng)

    def _episode_log(self, ids: Any, terminated: Any) -> dict[str, float]:
        xp, ref = self.xp, self._ref
        steps = as_float(xp.clip(self._episode_len[ids], 1, None), ref) * self.dt
        names = [f"/episode_reward/{k}" for k in self._episode_sums]
        values = [(v[ids] / steps).mean() for v in self._episode_sums.values()]
        names += ["/episode/terminated_frac", "/episode/length_s", "/curriculum/mean_level",
                  "/curriculum/wrench_level"]  # fmt: skip
        values += [as_float(terminated[ids], ref).mean(), steps.mean(),
                   as_float(self.level, ref).mean(), self.wrench_level.mean()]  # fmt: skip
        host = to_numpy(xp.stack(values))  # one copy off the device
        return {k: float(v) for k, v in zip(names, host, strict=True)}

    def _reset_envs(self, ids: Any) -> None:
        n = int(ids.shape[0])
        rng, ref, xp = self.rng, self._ref, self.xp
        # physics state
        self.batch.reset(self._batch_ids(ids), stage=mujoco.mjtStage.mjSTAGE_NONE)
        q = xp.broadcast_to(self._q_stand, (n, self._q_stand.shape[0]))
        q = copy(q)
        det = self.cfg.deterministic_spawn
        yaw = zeros(ref, (n,)) if det else draw_uniform(rng, -np.pi, np.pi, (n,), ref)
        nominal = like(ref, NOMINAL_Q)
        q[:, self.layout.leg_q] = nominal + (
            0.0 if det else draw_uniform(rng, -0.05, 0.05, (n, 12), ref)
        )
        jitter = zeros(ref, (n, 2)) if det else draw_uniform(rng, -0.3, 0.3, (n, 2), ref)
        if self._tile_origins is not None:
            xy = self._tile_origins[self.level[ids], self.column[ids], 0:2] + jitter
        else:
            xy = jitter if det else draw_uniform(rng, -1.0, 1.0, (n, 2), ref)
        z = C.SPAWN_BASE_HEIGHT + self.terrain.height_at(xy)
        set_base_pose_mj(q, xp.concatenate([xy, z[:, None]], axis=-1), yaw)
        self.spawn_xy[ids] = xy
        self._qpos[ids] = q
        self._qvel[ids] = 0.0
        self._ctrl[ids] = 0.0
        self._ctrl[ids[:, None], self._sidx.leg_actuators[None, :]] = nominal
        self._xfrc[ids] = 0.0
        self.randomization.reset(ids, rng)
        self.batch.forward(self._batch_ids(ids))
        # controllers and generator
        self.tg.reset(ids, zeros(ref, (n,)) if det else draw_uniform(rng, -np.pi, np.pi, (n,), ref))
        self.gen.reset(ids)
        self.pushes.reset(ids)
        lo, hi = self.cfg.wrench.episode_scale
        top = xp.clip(hi * self.wrench_level[ids], lo, None)
        self.wrench_scale[ids] = draw_uniform(rng, lo, top, (n,), ref)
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
            self._sidx,
            self._qpos[ids],
            self._qvel[ids],
            self._act_force[ids],
            self._cfrc_ext[ids],
            self._xfrc[ids],
        )
        self.prev_foot_pos[ids] = s.foot_pos_w
