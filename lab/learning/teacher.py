"""PPO teacher configuration (rsl-rl-lib 5.5.1 runner dict) for the locomotion env.

Two variants share everything but the actor's observation groups (paper Fig. 8):
``wrench_obs=True`` feeds the wrench observation o_w (eq. 6), ``False`` leaves it out; the
wrench is applied to the robot in both. The critic always sees every teacher group.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

TEACHER_GROUPS = ("proprio", "height_scan", "wrench", "privileged")
STEPS_PER_ENV = 24  # rollout steps per env and iteration, teacher and student alike
SAVE_INTERVAL = 25  # iterations between checkpoints, teacher and student alike


@dataclass
class PpoConfig:
    """rsl-rl's PPO settings of a teacher run (the runner's ``algorithm``) and the action
    distribution's initial standard deviation ``init_std``."""

    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    clip_param: float = 0.2
    gamma: float = 0.99
    lam: float = 0.95
    value_loss_coef: float = 1.0
    entropy_coef: float = 0.005
    learning_rate: float = 1e-3
    max_grad_norm: float = 1.0
    schedule: Literal["adaptive", "fixed"] = "adaptive"
    desired_kl: float = 0.01
    init_std: float = 0.5

    def __post_init__(self) -> None:
        if self.num_learning_epochs < 1 or self.num_mini_batches < 1:
            raise ValueError("ppo: num_learning_epochs and num_mini_batches must be >= 1")
        for k in ("clip_param", "learning_rate", "max_grad_norm", "desired_kl", "init_std"):
            v = getattr(self, k)
            if not v > 0.0:
                raise ValueError(f"ppo.{k} must be > 0, got {v}")
        if not (0.0 < self.gamma <= 1.0 and 0.0 <= self.lam <= 1.0):
            raise ValueError(
                f"ppo: gamma must be in (0, 1] and lam in [0, 1]; got {self.gamma}, {self.lam}"
            )


def teacher_train_cfg(
    wrench_obs: bool = True,
    num_steps_per_env: int = STEPS_PER_ENV,
    save_interval: int = SAVE_INTERVAL,
    hidden: tuple[int, ...] = (256, 128, 64),
    ppo: PpoConfig | None = None,
) -> dict:
    ppo = ppo or PpoConfig()
    algorithm = {k: v for k, v in dataclasses.asdict(ppo).items() if k != "init_std"}
    actor_groups = [g for g in TEACHER_GROUPS if wrench_obs or g != "wrench"]
    encoders = {
        "height_scan": {"hidden": [64], "out": 24},
        "privileged": {"hidden": [64], "out": 16},
        "wrench": {"hidden": [64], "out": 16},
    }
    return {
        "num_steps_per_env": num_steps_per_env,
        "save_interval": save_interval,
        "obs_groups": {"actor": actor_groups, "critic": list(TEACHER_GROUPS)},
        "actor": {
            "class_name": "lab.learning.models:EncodedMLPModel",
            "hidden_dims": list(hidden),
            "activation": "elu",
            "obs_normalization": True,
            "encoders": encoders,
            "distribution_cfg": {
                "class_name": "rsl_rl.modules.distribution:GaussianDistribution",
                "init_std": ppo.init_std,
                "std_type": "scalar",
            },
        },
        "critic": {
            "class_name": "rsl_rl.models:MLPModel",
            "hidden_dims": list(hidden),
            "activation": "elu",
            "obs_normalization": True,
        },
        "algorithm": {"class_name": "rsl_rl.algorithms:PPO", **algorithm},
        "check_for_nan": True,
    }
