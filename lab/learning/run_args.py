"""The typed settings of a training run (``python -m lab.train teacher|student``), as
tyro reads them from the command line: the run's own flags, and the env, PPO and
distillation configurations nested under ``--env.*``, ``--ppo.*`` and ``--distill.*``.
``env_config`` resolves them into the env configuration a run trains on."""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from lab.envs.locomotion.config import LocomotionEnvConfig, RewardWeights
from lab.learning.student import DistillConfig
from lab.learning.teacher import SAVE_INTERVAL, STEPS_PER_ENV, PpoConfig
from lab.learning.variants import StudentVariant
from lab.paths import REPO, RUNS_DIR


@dataclass
class RunArgs:
    """What every training run takes: its name and seed, the rollout's size, how long it
    runs and how often it saves, where the physics and the terms run, and where files go."""

    run_name: str = "run"
    seed: int = 0
    num_envs: int = 256
    iterations: int = 1000  # total iterations of the run (resumes count towards it)
    steps_per_env: int = STEPS_PER_ENV
    save_interval: int = SAVE_INTERVAL
    threads: int = 1  # MuJoCo batch threads (torch always uses 1)
    terrain: Literal["grid", "plane"] = "grid"
    resume: bool = True
    max_minutes: float = 0.0  # stop cleanly after this wall time (0: no limit)
    # of the policy, and with --backend warp of the whole env (physics and terms)
    device: Literal["cpu", "cuda"] = "cpu"
    arrays: Literal["numpy", "torch"] = "numpy"  # the env's terms on the CPU (cuda: torch)
    backend: Literal["mujoco", "warp"] = "mujoco"  # physics: MuJoCo C or MuJoCo Warp (CPU)
    policies_dir: Path = RUNS_DIR
    log_dir: Path = REPO / "runs"
    # every other env setting (``--env.terrain.*``, ``--env.commands.*``, ``--env.wrench.*``,
    # ...); the fields the flags above set are theirs (``ENV_FLAGS``)
    env: LocomotionEnvConfig = field(default_factory=LocomotionEnvConfig)


@dataclass
class TeacherArgs(RunArgs):
    """Train a PPO teacher (paper Sec. III-D, Fig. 7a)."""

    run_name: str = "teacher_wrench_s0"
    iterations: int = 3000
    wrench_obs: bool = True  # feed the wrench observation o_w (False: paper Fig. 8 baseline)
    # announced step pushes per second and robot (lab/envs/locomotion/pushes.py; 0: off)
    step_pushes: float = 0.0
    # the command process: "changing" (held episodes and the MPC's changing stream, as the
    # deployed teacher was trained) or "held" (every command held 4-8 s, as the Fig. 8 runs)
    commands: Literal["changing", "held"] = "changing"
    # kg m^2 about the base's roll, pitch, yaw axes: U(0, x) added to the base's inertia
    # per episode (RandomizationConfig.base_inertia_add), the inertia of a carried arm
    base_inertia: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # the reward weights (a fine-tune may change them; config.json's env records them)
    rewards: RewardWeights = field(default_factory=RewardWeights)
    # branch a new run from another run's checkpoint (weights, optimiser, curriculum
    # levels, iteration count, progress and evaluation rows); ignored once the run has its own
    init_from: Path | None = None
    ppo: PpoConfig = field(default_factory=PpoConfig)  # the PPO settings (``--ppo.*``)


@dataclass
class StudentArgs(RunArgs):
    """Distil a recurrent student from a teacher, DAgger-style (paper Sec. III-D, Fig. 7b)."""

    run_name: str = "student_ours_s0"
    iterations: int = 1500
    variant: StudentVariant = "ours"
    teacher: Path = REPO / "policies" / "teacher"  # a shipped teacher or a run directory
    distill: DistillConfig = field(default_factory=DistillConfig)  # ``--distill.*``


# env fields a run's own flags set: ``--env.<field>`` may not set them as well
ENV_FLAGS = {
    "num_envs": "--num-envs", "seed": "--seed", "num_threads": "--threads",
    "backend": "--backend", "arrays": "--arrays", "sim_device": "--device",
    "terrain.mode": "--terrain", "wrench.step_pushes": "--step-pushes (teacher)",
    "randomization.base_inertia_add": "--base-inertia (teacher)",
}  # fmt: skip


def _get(cfg, dotted: str):
    for part in dotted.split("."):
        cfg = getattr(cfg, part)
    return cfg


def check_run_args(args: RunArgs) -> None:
    """SystemExit when the run's flags contradict: CUDA without Warp, an ``--env.*`` field
    that a run flag owns (``ENV_FLAGS``), rewards given twice."""
    if args.device == "cuda" and args.backend != "warp":
        raise SystemExit("--device cuda needs --backend warp: MuJoCo C steps on the CPU")
    default = LocomotionEnvConfig()
    for name, flag in ENV_FLAGS.items():
        if _get(args.env, name) != _get(default, name):
            raise SystemExit(f"--env.{name.replace('_', '-')}: set it with {flag}")
    if isinstance(args, TeacherArgs):
        run_rewards(args)


def env_config(args, seed: int, step_pushes: float, base_inertia: tuple[float, float, float]):
    """The training env config of a teacher or student run: its envs, seed, threads,
    physics backend and device, terrain mode, announced step pushes and added base
    inertia. ``--device cuda`` with ``--backend warp`` puts the whole env on the GPU
    (tensor terms on the rank's device); ``--arrays torch`` computes the terms on tensors
    on the CPU as well."""
    from lab.envs.locomotion.config import make_env_config
    from lab.learning.distributed import World

    check_run_args(args)
    env_cfg = make_env_config(**{f.name: copy.deepcopy(getattr(args.env, f.name))
                                 for f in dataclasses.fields(LocomotionEnvConfig)})  # fmt: skip
    env_cfg.num_envs, env_cfg.seed = args.num_envs, seed
    env_cfg.num_threads = args.threads
    env_cfg.backend = args.backend
    env_cfg.arrays = args.arrays
    if args.device == "cuda":
        env_cfg.arrays, env_cfg.sim_device = "torch", World.from_env().device("cuda")
    env_cfg.terrain.mode = args.terrain
    env_cfg.wrench.step_pushes = step_pushes
    env_cfg.randomization.base_inertia_add = base_inertia
    return env_cfg


def run_rewards(args: TeacherArgs) -> RewardWeights:
    """The reward weights: ``--rewards.*`` or ``--env.rewards.*`` (not both)."""
    default = RewardWeights()
    if args.rewards != default and args.env.rewards != default:
        raise SystemExit("set the reward weights with --rewards.* or --env.rewards.*, not both")
    return args.rewards if args.rewards != default else args.env.rewards
