"""The trained locomotion policy driving one full ALMA ``MjData`` (arm attached), at 50 Hz.

It computes the policy's observation groups with the *same* term functions as the
training env (``lab.envs.locomotion.observations``), from a ``LocoState`` of the single
simulation, with the wrench prediction supplied by the caller (the MPC's, or zeros), and
writes the leg PD targets produced by the trajectory generator + residuals. Privileged
groups are filled from what the simulator knows (the teacher needs them).

A policy brings its own contract: the env configuration recorded with its checkpoint
(``config.json``'s ``"env"``: gait, observation groups and scan pattern, rates) configures
the controller, not today's defaults, and the observation layout recorded beside it (group
-> [(term, width)]) must be what this code produces from that configuration, term by term
(``check_contract``); a policy without a record (a bare callable) runs under the defaults.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import zip_longest

import mujoco
import numpy as np
import torch
from tensordict import TensorDict

from lab.envs.locomotion.config import (
    LocomotionEnvConfig,
    env_config_from_dict,
    make_env_config,
)
from lab.envs.locomotion.gait import ACTION_DIM, NOMINAL_Q, TrajectoryGenerator, swing_height
from lab.envs.locomotion.observations import (
    TERMS,
    FlatGround,
    HeightLookup,
    TermInputs,
    compute_group,
    group_layout,
    scan_offsets,
)
from lab.envs.locomotion.state import LocoState, ModelIndex, state_from_arrays
from lab.learning.occlusion import occlude_wrench
from lab.learning.policy import PolicyLoadError
from lab.robot import constants as C
from lab.robot.conventions import JointLayout
from lab.robot.description import RobotDescription
from lab.wrench import N_HORIZONS, wrench_world_to_base

# Nm s/rad the stance PD adds to the leg actuators' own damping (``C.LEG_KD``): with the
# actuators' 2 alone the loaded base rocks at about 1.7 Hz while the arm holds a target.
STAND_DAMPING = 8.0


@dataclass
class LocomotionInputs:
    """What the caller provides every policy step."""

    command: np.ndarray  # (3,) v_x, v_y (base heading frame), w_z
    wrench_pred_b: np.ndarray  # (5, 6) predicted wrench on the base, base frame, N / Nm
    # horizons whose prediction the policy does not see (paper Sec. IV-H): their inputs
    # are replaced by samples of the policy normaliser's running mean and variance
    occlusion: np.ndarray = field(default_factory=lambda: np.zeros(N_HORIZONS, dtype=bool))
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
        self.model = model
        self.idx = ModelIndex.of(model, JointLayout.of(desc))
        self.terrain = terrain if terrain is not None else FlatGround()
        self.rng = np.random.default_rng(0)
        self.action = np.zeros((1, ACTION_DIM))
        self.prev_action = np.zeros((1, ACTION_DIM))
        self.prev_prev_action = np.zeros((1, ACTION_DIM))
        self._default_cfg = env_cfg
        self._configure(policy, self.config_for(policy))

    def config_for(self, policy) -> LocomotionEnvConfig:
        """The configuration ``policy`` runs under: the one recorded with its checkpoint
        (evaluation variant), else the controller's default. Raises ``PolicyLoadError``
        when the record cannot be read or its layout is not what this code produces."""
        record = getattr(policy, "config", None)
        env = record.get("env") if isinstance(record, dict) else None
        if env is None:
            return self._default_cfg or make_env_config(play=True)
        where = getattr(policy, "path", "the policy")
        try:
            cfg, _ = env_config_from_dict(env)
        except (TypeError, ValueError) as e:
            raise PolicyLoadError(f"{where}: the recorded env config is unusable ({e})") from e
        self.check_contract(policy, cfg)
        return cfg

    def check_contract(self, policy, cfg: LocomotionEnvConfig) -> None:
        """The observation layout recorded with ``policy`` (``LoadedPolicy.layout``), for
        every group it reads, equals what ``cfg``'s terms produce here, term by term and
        width by width; otherwise ``PolicyLoadError`` names the checkpoint and the first
        differing term."""
        layout = getattr(policy, "layout", None)
        if not isinstance(layout, dict):
            return
        where = getattr(policy, "path", "the policy")
        probe = self._term_inputs(
            mujoco.MjData(self.model),
            cfg,
            TrajectoryGenerator(cfg.gait, self.idx.geometry, 1),
            scan_offsets(cfg.observations.scan_radii, cfg.observations.scan_points),
            np.zeros(3),
            np.zeros((N_HORIZONS, 6)),
        )
        for g in getattr(policy, "groups", layout):
            want = [(str(t), int(w)) for t, w in layout.get(g, [])]
            terms = tuple(cfg.observations.groups.get(g, ()))
            unknown = [t for t in terms if t not in TERMS]
            if g not in cfg.observations.groups or unknown:
                what = f"term {unknown[0]!r}" if unknown else "the group"
                raise PolicyLoadError(
                    f"{where}: observation group {g!r}: {what} is not one this code can produce"
                )
            have = group_layout(probe, terms)
            missing = ("(none)", 0)
            for i, (w, h) in enumerate(zip_longest(want, have, fillvalue=missing)):
                if w != h:
                    raise PolicyLoadError(
                        f"{where}: observation group {g!r}, term {i}: the checkpoint has "
                        f"{w[0]!r} of width {w[1]}, this code produces {h[0]!r} of width {h[1]}"
                    )

    def _configure(self, policy, cfg: LocomotionEnvConfig) -> None:
        self.cfg, self.policy = cfg, policy
        self._wrench_input = str(getattr(policy, "wrench_input", "prediction"))
        self.tg = TrajectoryGenerator(cfg.gait, self.idx.geometry, 1)
        self.scan = scan_offsets(cfg.observations.scan_radii, cfg.observations.scan_points)
        self.dt = cfg.policy_dt
        self.reset()

    def reset(self) -> None:
        """Forget the action history and restart the gait (and any recurrent state)."""
        self.decoded_wrench_b: np.ndarray | None = None
        self.action = np.zeros((1, ACTION_DIM))
        self.prev_action = np.zeros((1, ACTION_DIM))
        self.prev_prev_action = np.zeros((1, ACTION_DIM))
        self.tg.reset(np.array([0]), np.zeros(1))
        reset = getattr(self.policy, "reset", None)
        if callable(reset):
            reset()

    def set_policy(self, policy) -> None:
        """Drive the legs with ``policy`` under its own recorded configuration; on a
        ``PolicyLoadError`` (module docstring) nothing changes."""
        self._configure(policy, self.config_for(policy))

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
        return self._term_inputs(data, self.cfg, self.tg, self.scan, inp.command,
                                 inp.wrench_pred_b, inp.external_wrench_b)  # fmt: skip

    def _term_inputs(
        self,
        data: mujoco.MjData,
        cfg: LocomotionEnvConfig,
        tg: TrajectoryGenerator,
        scan: np.ndarray,
        command: np.ndarray,
        wrench_pred_b: np.ndarray,
        external_wrench_b: np.ndarray | None = None,
    ) -> TermInputs:
        s = self.state(data)
        pred = np.asarray(wrench_pred_b, dtype=float).reshape(1, N_HORIZONS, 6).copy()
        pred = np.where(np.isfinite(pred), pred, 0.0)
        if external_wrench_b is not None:
            ext_b = np.asarray(external_wrench_b, dtype=float).reshape(1, 6)
            ext_b = np.where(np.isfinite(ext_b), ext_b, 0.0)
        else:
            ext_b = wrench_world_to_base(s.R_wb, data.xfrc_applied[self.idx.base_body][None])
        return TermInputs(
            state=s,
            command=np.asarray(command, dtype=float).reshape(1, 3),
            action=self.action,
            prev_action=self.prev_action,
            prev_prev_action=self.prev_prev_action,
            phase=tg.phase,
            frequency=tg.frequency,
            swing_height=swing_height(tg.phase, cfg.gait.apex_height),
            wrench_pred_b=pred,
            wrench_pred_noisy_b=pred,
            external_wrench_b=ext_b,
            unobserved_coeffs=np.zeros((1, 6)),
            friction=np.ones(1),
            payload=np.zeros((1, 4)),
            motor_strength=np.ones(1),
            terrain=self.terrain,
            scan_offsets=scan,
            rng=self.rng,
        )

    def read_groups(self) -> list[str]:
        """The observation groups computed each step: those the policy reads (its
        ``groups``), or every group of the configuration for a policy that does not say."""
        groups = self.cfg.observations.groups
        wanted = getattr(self.policy, "groups", None)
        if wanted is None:
            return list(groups)
        return [g for g in groups if g in wanted]

    def observations(self, data: mujoco.MjData, inp: LocomotionInputs) -> TensorDict:
        """The observation groups of ``read_groups`` (batch 1), the occluded horizons of
        the wrench groups replaced (``occlude_wrench``)."""
        ti = self.term_inputs(data, inp)
        terms = self.cfg.observations.groups
        groups = {g: torch.from_numpy(compute_group(ti, terms[g])) for g in self.read_groups()}
        occluded = np.flatnonzero(np.asarray(inp.occlusion, dtype=bool).reshape(-1)[:5])
        occlude_wrench(groups, self.policy, occluded.tolist(), self.rng)
        return TensorDict(groups, batch_size=[1])

    @property
    def wrench_input(self) -> str:
        """What fills the policy's wrench observation: ``"prediction"`` (the caller's, the
        MPC's) or ``"decoded"`` (the student's own decoded current external wrench of the
        previous step, at all five horizons)."""
        return self._wrench_input

    def step(self, data: mujoco.MjData, inp: LocomotionInputs) -> np.ndarray:
        """One policy step: observe, act, advance the gait, write leg targets into
        ``data.ctrl``; returns the action (16,). After it, ``decoded_wrench_b`` is a
        student's decoded current external wrench on the base (6,), else None."""
        if self.wrench_input == "decoded":
            w = self.decoded_wrench_b if self.decoded_wrench_b is not None else np.zeros(6)
            pred = np.where(np.isnan(inp.wrench_pred_b), np.nan, np.tile(w, (N_HORIZONS, 1)))
            inp = LocomotionInputs(inp.command, pred, inp.occlusion, inp.external_wrench_b)
        obs = self.observations(data, inp)
        with torch.no_grad():
            a = self.policy(obs).detach().cpu().numpy().astype(np.float64)
        decoded = getattr(self.policy, "decoded_wrench", None)
        w_dec = decoded() if callable(decoded) else None
        self.decoded_wrench_b = None
        if isinstance(w_dec, torch.Tensor) and bool(torch.isfinite(w_dec).all()):
            self.decoded_wrench_b = w_dec[0].numpy().astype(np.float64)
        if a.shape != (1, ACTION_DIM) or not np.all(np.isfinite(a)):
            a = np.zeros((1, ACTION_DIM))  # a broken policy output never reaches the motors
        self.prev_prev_action[:] = self.prev_action
        self.prev_action[:] = self.action
        self.action[:] = np.clip(a, -self.cfg.gait.action_clip, self.cfg.gait.action_clip)
        q_target = self.tg.step(self.action, self.dt)
        data.ctrl[self.idx.leg_actuators] = q_target[0]
        return self.action[0].copy()

    def stand(self, data: mujoco.MjData, damping: float = STAND_DAMPING) -> None:
        """No policy: hold the nominal stance with the joint PD, with ``damping`` (Nm s/rad)
        added to the actuators' own through the position target,
        ``q* = q_nom - (d / k_p) q'``, so that ``tau = k_p (q_nom - q) - (k_v + d) q'``.
        Called at every physics step (the target follows the joint velocity)."""
        qd = data.qvel[self.idx.layout.leg_v]
        data.ctrl[self.idx.leg_actuators] = NOMINAL_Q - (damping / C.LEG_KP) * qd
