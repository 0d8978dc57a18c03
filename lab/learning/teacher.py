"""PPO teacher configuration (rsl-rl-lib 5.5.1 runner dict) for the locomotion env.

Two variants share everything but the actor's observation groups (paper Fig. 8):
``wrench_obs=True`` feeds the wrench observation o_w (eq. 6), ``False`` leaves it out; the
wrench is applied to the robot in both. The critic always sees every teacher group.
"""

from __future__ import annotations

TEACHER_GROUPS = ("proprio", "height_scan", "wrench", "privileged")
STEPS_PER_ENV = 24  # rollout steps per env and iteration, teacher and student alike
SAVE_INTERVAL = 25  # iterations between checkpoints, teacher and student alike


def teacher_train_cfg(
    wrench_obs: bool = True,
    num_steps_per_env: int = STEPS_PER_ENV,
    save_interval: int = SAVE_INTERVAL,
    hidden: tuple[int, ...] = (256, 128, 64),
) -> dict:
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
                "init_std": 0.5,
                "std_type": "scalar",
            },
        },
        "critic": {
            "class_name": "rsl_rl.models:MLPModel",
            "hidden_dims": list(hidden),
            "activation": "elu",
            "obs_normalization": True,
        },
        "algorithm": {
            "class_name": "rsl_rl.algorithms:PPO",
            "num_learning_epochs": 5,
            "num_mini_batches": 4,
            "clip_param": 0.2,
            "gamma": 0.99,
            "lam": 0.95,
            "value_loss_coef": 1.0,
            "entropy_coef": 0.005,
            "learning_rate": 1e-3,
            "max_grad_norm": 1.0,
            "schedule": "adaptive",
            "desired_kl": 0.01,
        },
        "check_for_nan": True,
    }
