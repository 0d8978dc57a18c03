"""Configuration of the locomotion environment (dataclasses, copied per run).

Reward weights are named like the reward terms in ``rewards.py``; observation groups list
term names from ``observations.py``. ``make_env_config(play=False)`` is the training
configuration; ``play=True`` turns off randomisation for evaluation.
``env_config_from_dict`` rebuilds a configuration recorded with a checkpoint
(``config.json``'s ``"env"``, written by ``LocomotionEnvConfig.to_dict``).
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from typing import Any

from lab.envs.locomotion.gait import GaitConfig
from lab.wrench.config import WrenchGeneratorConfig


@dataclass
class TerrainConfig:
    kinds: tuple[str, ...] = ("flat", "rough", "steps", "stairs")
    num_rows: int = 10  # difficulty levels
    seed: int = 0
    tile_size: float = 8.0
    resolution: float = 0.1  # m; 0.05 triples contacts per foot (24 vs 8) and halves speed
    border: float = 2.0
    curriculum: bool = True
    max_init_level: int = 3  # new robots start on rows 0..max_init_level
    difficulty_range: tuple[float, float] = (0.0, 1.0)  # of the rows, linearly
    # "plane" trains on a flat plane instead of the heightfield grid (fast smoke runs)
    mode: str = "grid"


@dataclass
class CommandConfig:
    """Base velocity commands, as the MPC sends them: |v_xy| <= 0.5 m/s, |w_z| <= 0.5 rad/s.
    Held and changing episodes; see ``commands.py`` for the process."""

    max_lin: float = 0.5  # m/s, norm of (v_x, v_y)
    max_yaw: float = 0.5  # rad/s
    standing_prob: float = 0.15  # a target is zero
    changing_prob: float = 0.6  # an episode's commands change (the MPC's stream)
    held_time: tuple[float, float] = (4.0, 8.0)  # s between targets, held episodes
    resample_time: tuple[float, float] = (0.5, 4.0)  # s between targets, changing episodes
    flip_prob: float = 0.3  # a changing target is the current command reversed
    step_prob: float = 0.25  # a changing target is reached at once (else ramped)
    ramp_lin_acc: tuple[float, float] = (0.25, 2.0)  # m/s^2 on v_x, v_y (w_z scaled)


BASE_INERTIA_MAX = 20.0  # kg m^2 per axis: over four times the heavy arm's 90th percentile


def check_base_inertia(values: tuple[float, ...]) -> tuple[float, float, float]:
    """``values`` as a ``base_inertia_add``: three numbers in [0, ``BASE_INERTIA_MAX``]
    kg m^2, else ``ValueError`` saying so."""
    vals = tuple(float(x) for x in values)
    if len(vals) != 3 or not all(0.0 <= x <= BASE_INERTIA_MAX for x in vals):
        raise ValueError(
            f"base inertia must be three values in [0, {BASE_INERTIA_MAX:g}] kg m^2 "
            f"(roll, pitch, yaw); got {tuple(values)}"
        )
    return vals  # type: ignore[return-value]


@dataclass
class RandomizationConfig:
    friction: tuple[float, float] = (0.4, 1.2)
    payload_kg: tuple[float, float] = (-3.0, 5.0)
    com_offset: float = 0.05  # m, uniform in a cube on the base COM
    motor_strength: tuple[float, float] = (0.9, 1.1)  # scales leg kp and kd
    # kg m^2 about the base's (roll, pitch, yaw) axes: U(0, x) added to the base's inertia
    # per axis and episode, the inertia of an arm the robot carries rigidly (the heavy
    # arm's about the base origin: median (2.1, 2.3, 0.9), 90th percentile (4.6, 5.2, 2.8)
    # over its joint ranges). Zero (the default): the bare trunk's inertia.
    base_inertia_add: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # observation noise (uniform, +-) for the proprioceptive group
    noise_lin_vel: float = 0.05
    noise_ang_vel: float = 0.1
    noise_gravity: float = 0.02
    noise_joint_pos: float = 0.01
    noise_joint_vel: float = 0.5
    # student groups (noisy scan / noisy wrench prediction), paper Sec. III-D
    scan_noise: float = 0.03  # m
    wrench_noise_rel: float = 0.1  # fraction of the generator's half range
    enabled: bool = True

    def __post_init__(self) -> None:
        self.base_inertia_add = check_base_inertia(self.base_inertia_add)

    def observation_noise(self) -> dict[str, float]:
        """The proprioceptive terms' noise amplitudes, by term; none when off."""
        if not self.enabled:
            return {}
        names = ("lin_vel", "ang_vel", "gravity", "joint_pos", "joint_vel")
        return {k: getattr(self, f"noise_{k}") for k in names}


@dataclass
class WrenchConfig:
    """Wrench sequence generator on the base (paper Sec. III-C)."""

    observed: bool = True  # apply the smooth, predicted part
    unobserved: bool = True  # apply the acceleration-proportional + noise part
    scale: float = 1.0  # multiplies w_min / w_max
    # Per-episode factor on the generated wrench (observed and predicted alike), so that
    # episodes range from a bare robot to the heaviest arm; 1.0 everywhere = the paper.
    episode_scale: tuple[float, float] = (0.0, 1.0)
    # Per-robot curriculum on the upper end of ``episode_scale``, moved with the terrain
    # level: a robot that finished its episode tracking its command (the terrain's promotion
    # rule) gets ``curriculum_step`` more, one that fell ``curriculum_step`` less, never
    # below ``curriculum_start``. So robots climb terrain and wrench together. Without it
    # the full wrench topples the bare trajectory generator (zero action) in 37 of 64
    # episodes within 10 s and PPO learns to stand rather than walk. A global rule on the
    # fall rate (tried first) never moved: the terrain curriculum keeps falls near its
    # equilibrium. Off: the full range from the start (evaluation).
    curriculum: bool = True
    curriculum_start: float = 0.2
    curriculum_step: float = 0.1
    # Announced step pushes (``pushes.py``): expected new pushes per second and robot while
    # none is pending (0: off, the paper's smooth generator only), their magnitude (N,
    # times the robot's wrench curriculum level), duration (s) and announcement lead (s).
    step_pushes: float = 0.0
    step_push_force: tuple[float, float] = (30.0, 250.0)
    step_push_duration: tuple[float, float] = (0.5, 1.5)
    step_push_lead: tuple[float, float] = (1.0, 2.0)

    def generator_config(self, dt: float) -> WrenchGeneratorConfig:
        """The wrench sequence generator's configuration: its default ranges times
        ``scale``, stepped every ``dt``, with the parts switched as here."""
        base = WrenchGeneratorConfig()
        return dataclasses.replace(
            base,
            w_min=tuple(self.scale * v for v in base.w_min),
            w_max=tuple(self.scale * v for v in base.w_max),
            dt=dt,
            observed_enabled=self.observed,
            unobserved_enabled=self.unobserved,
        )


@dataclass
class RewardWeights:
    """Miki et al. 2022 (supplement S7) terms; the paper raises base orientation, v_z and
    roll/pitch-rate weights. Calibrated so that the bare trajectory generator (zero
    action) trotting under the wrench scores clearly positive per step (tracking ~0.9/s,
    penalties ~-0.7/s): with ``only_positive`` a negative sum would give PPO no signal
    but survival."""

    lin_vel_tracking: float = 3.0
    ang_vel_tracking: float = 1.5
    lin_vel_z: float = -2.0
    ang_vel_xy: float = -0.1
    ang_vel_xy_standing: float = 0.0  # roll/pitch rate at a standing command only
    orientation: float = -4.0
    base_height: float = -10.0
    foot_clearance: float = -0.25
    collision: float = -1.0
    joint_velocity: float = -1e-4
    joint_acceleration: float = -1e-7
    action_rate: float = -0.01
    action_smoothness: float = -0.005
    torque: float = -1e-5
    slip: float = -0.2
    termination: float = -50.0
    # legged_gym's habit: clip the per-step sum of the other terms at 0, so an early
    # policy whose penalties outweigh tracking does not learn to fall on purpose; the
    # termination penalty is added after the clip.
    only_positive: bool = True


@dataclass
class ObservationConfig:
    """Observation groups -> term names (see ``observations.TERMS``)."""

    groups: dict[str, tuple[str, ...]] = field(
        default_factory=lambda: {
            "proprio": (
                "command",
                "gravity_base",
                "base_lin_vel",
                "base_ang_vel",
                "joint_pos",
                "joint_vel",
                "prev_action",
                "leg_phase",
                "leg_frequency",
            ),
            "height_scan": ("foot_scan",),
            "wrench": ("wrench_prediction", "command", "base_lin_vel", "base_ang_vel"),
            "privileged": (
                "friction",
                "foot_contact",
                "foot_force",
                "external_wrench",
                "unobserved_coeffs",
                "terrain_normal",
                "payload",
                "motor_strength",
            ),
            # student inputs (paper Fig. 7b), produced by the same env
            "height_scan_noisy": ("foot_scan_noisy",),
            "wrench_noisy": ("wrench_prediction_noisy", "command", "base_lin_vel", "base_ang_vel"),
            "decoder_targets": ("external_wrench", "unobserved_coeffs_norm"),
        }
    )
    scan_radii: tuple[float, ...] = (0.1, 0.2)
    scan_points: tuple[int, ...] = (8, 10)


@dataclass
class LocomotionEnvConfig:
    num_envs: int = 256
    seed: int = 0
    arm: str = "none"  # robot the env simulates (training: bare ANYmal)
    physics_dt: float = 0.005
    decimation: int = 4  # policy at 50 Hz (the paper's generator dt 0.02 s)
    episode_length_s: float = 20.0
    num_threads: int = 1  # MuJoCo C threads of the mujoco backend
    # the physics: "mujoco" (MuJoCo C, mujoco.batch) or "warp" (MuJoCo Warp)
    backend: str = "mujoco"
    # where the env's state and terms live: "numpy" (host arrays) or "torch" (tensors
    # over the physics' own memory, on ``sim_device``: no per-step host copies)
    arrays: str = "numpy"
    sim_device: str = "cpu"  # the warp backend's device: "cpu" or "cuda[:k]"
    gait: GaitConfig = field(default_factory=GaitConfig)
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    commands: CommandConfig = field(default_factory=CommandConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    wrench: WrenchConfig = field(default_factory=WrenchConfig)
    rewards: RewardWeights = field(default_factory=RewardWeights)
    observations: ObservationConfig = field(default_factory=ObservationConfig)
    # experiments: spawn every robot identically (heading 0, nominal joints, same gait
    # phase, at its tile centre), so runs differ only by what the experiment varies
    deterministic_spawn: bool = False
    termination_tilt_deg: float = 60.0
    termination_height: float = 0.25  # m, base above the terrain under it

    @property
    def policy_dt(self) -> float:
        return self.physics_dt * self.decimation

    @property
    def max_episode_length(self) -> int:
        return round(self.episode_length_s / self.policy_dt)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def make_env_config(play: bool = False, **overrides) -> LocomotionEnvConfig:
    """The training configuration, or its evaluation variant (``play``: no randomisation
    or observation noise, no curriculum)."""
    cfg = LocomotionEnvConfig(**overrides)
    return _play_variant(cfg) if play else cfg


def _play_variant(cfg: LocomotionEnvConfig) -> LocomotionEnvConfig:
    """``cfg`` without randomisation, terrain curriculum or wrench curriculum (in place)."""
    cfg.randomization = dataclasses.replace(cfg.randomization, enabled=False)
    cfg.terrain = dataclasses.replace(cfg.terrain, curriculum=False)
    cfg.wrench = dataclasses.replace(cfg.wrench, curriculum=False)
    return cfg


def _as_recorded(default: Any, value: Any) -> Any:
    """``value`` read from JSON in the type of ``default``: lists back to tuples (nested
    too), a dict of term lists back to a dict of tuples."""
    if isinstance(default, tuple) and isinstance(value, list):
        return tuple(_as_recorded(default[0] if default else None, v) for v in value)
    if isinstance(default, dict) and isinstance(value, dict):
        inner = next(iter(default.values()), None)
        return {k: _as_recorded(inner, v) for k, v in value.items()}
    return value


def _from_dict(cls: type, d: dict, prefix: str, unknown: list[str]) -> Any:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown += [f"{prefix}{k}" for k in d if k not in names]
    base = cls()
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in d:
            continue  # recorded before the field existed: today's default
        value, default = d[f.name], getattr(base, f.name)
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint) and isinstance(value, dict):
            kwargs[f.name] = _from_dict(
                typing.cast(type, hint), value, f"{prefix}{f.name}.", unknown
            )
        else:
            kwargs[f.name] = _as_recorded(default, value)
    return cls(**kwargs)


def env_config_from_dict(d: dict, play: bool = True) -> tuple[LocomotionEnvConfig, list[str]]:
    """The configuration recorded as ``d`` (``LocomotionEnvConfig.to_dict``), as a
    ``LocomotionEnvConfig`` (``play``: its evaluation variant, as ``make_env_config``), and
    the dotted keys of ``d`` that the code no longer has (they are left out). Keys the
    record lacks keep today's defaults."""
    if not isinstance(d, dict):
        raise ValueError(f"an env config is a JSON object, got {type(d).__name__}")
    unknown: list[str] = []
    cfg = _from_dict(LocomotionEnvConfig, d, "", unknown)
    return (_play_variant(cfg) if play else cfg), unknown
