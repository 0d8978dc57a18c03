"""The training env on torch tensors (``arrays="torch"``) against the env on numpy.

Both run MuJoCo C (``mujoco.batch``); the torch env computes on tensors over the batch's
own memory. The two draw from different random streams, so the comparison removes every
draw that would matter: a deterministic spawn on the same tiles, no randomisation or
noise, no wrench, the command held. Then the same actions give the same observations,
rewards and states (float64 on both; measured over 2 s: the float32 observations equal,
base and joint positions within 1e-12; the bounds below leave room for other platforms).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lab.arrays import copy, like, to_numpy
from lab.envs.locomotion.config import make_env_config
from lab.envs.locomotion.env import LocomotionEnv

STEPS = 100  # policy steps, 2 s


def _env(arrays: str, mode: str, backend: str = "mujoco") -> LocomotionEnv:
    cfg = make_env_config(num_envs=6, seed=3, backend=backend)
    cfg.arrays = arrays
    cfg.terrain.mode = mode
    cfg.terrain.kinds = ("rough", "stairs")
    cfg.terrain.num_rows = 3
    cfg.terrain.tile_size = 4.0
    cfg.terrain.curriculum = False
    cfg.deterministic_spawn = True
    cfg.randomization.enabled = False
    cfg.wrench.episode_scale = (0.0, 0.0)
    cfg.wrench.unobserved = False
    cfg.wrench.curriculum = False
    env = LocomotionEnv(cfg)
    levels = np.array([0, 1, 2, 0, 1, 2])
    env.level[:] = like(env.level, levels)
    env._reset_envs(env._index)  # the same tiles in both
    env.commands.hold(np.array([0.3, 0.1, 0.2]))
    env._obs = env._compute_observations()
    return env


@pytest.mark.parametrize("mode", ["plane", "grid"])
def test_the_env_on_tensors_steps_like_the_env_on_arrays(mode):
    a_np, a_t = _env("numpy", mode), _env("torch", mode)
    assert isinstance(a_t._qpos, torch.Tensor) and isinstance(a_np._qpos, np.ndarray)
    for k in obs_keys(a_np):
        np.testing.assert_allclose(a_t.get_observations()[k], a_np.get_observations()[k])
    g = torch.Generator().manual_seed(0)
    worst = 0.0
    for k in range(STEPS):
        act = 0.3 * torch.randn(6, 16, generator=g)
        o_np, r_np, d_np, _ = a_np.step(act)
        o_t, r_t, d_t, _ = a_t.step(act)
        assert not d_np.any() and not d_t.any(), f"an episode ended at step {k}"
        assert r_t.dtype == torch.float32 and o_t["proprio"].dtype == torch.float32
        np.testing.assert_allclose(r_t.numpy(), r_np.numpy(), rtol=1e-5, atol=1e-6)
        for key in obs_keys(a_np):
            worst = max(worst, float((o_t[key] - o_np[key]).abs().max()))
    assert worst < 1e-5, f"observations differ by up to {worst:.1e}"
    np.testing.assert_allclose(to_numpy(a_t._qpos), a_np._qpos, atol=1e-9)
    assert np.ptp(a_np._qpos[:, 7:], axis=0).max() > 0.05  # the legs moved


def obs_keys(env: LocomotionEnv) -> list[str]:
    return list(env.cfg.observations.groups)


def test_the_env_on_tensors_resets_and_curriculum_run_on_tensors():
    """With everything random again: episodes end and restart, the curriculum moves, and
    every buffer stays a finite tensor."""
    cfg = make_env_config(num_envs=16, seed=1)
    cfg.arrays = "torch"
    cfg.terrain.num_rows = 3
    cfg.terrain.tile_size = 4.0
    cfg.wrench.step_pushes = 1.0
    cfg.episode_length_s = 1.0  # time-outs every 50 steps
    cfg.termination_tilt_deg = 15.0  # and falls
    env = LocomotionEnv(cfg)
    level0 = copy(env.level)
    g = torch.Generator().manual_seed(1)
    ends = 0
    for _ in range(150):
        obs, rew, done, extras = env.step(3.0 * torch.randn(16, 16, generator=g))  # falls
        ends += int(done.sum())
        assert all(bool(torch.isfinite(obs[k]).all()) for k in obs.keys())
        assert bool(torch.isfinite(rew).all())
        if done.any():
            assert "log" in extras and np.isfinite(extras["log"]["/episode/length_s"])
    assert ends >= 40  # 16 robots x 3 time-outs at least
    assert isinstance(env.level, torch.Tensor) and isinstance(env.gen._knots_world, torch.Tensor)
    # the terrain curriculum moved: robots that fell went down a level
    assert int(env.level.sum()) < int(level0.sum())


def test_training_on_tensor_terms_runs_resumes_and_records_it(tmp_path):
    """``lab.train teacher --arrays torch``: two PPO iterations on the tensor env, a
    resume to three, the config recording ``arrays``; a student distils on it too; and
    ``--device cuda`` without the warp backend is refused with the reason."""
    import json

    from lab.train import StudentArgs, TeacherArgs, train_student, train_teacher

    common = dict(num_envs=4, steps_per_env=8, save_interval=1, terrain="plane",
                  policies_dir=tmp_path / "p", log_dir=tmp_path / "l", arrays="torch")  # fmt: skip
    train_teacher(TeacherArgs(run_name="t", iterations=2, **common))  # type: ignore[arg-type]
    train_teacher(TeacherArgs(run_name="t", iterations=3, **common))  # type: ignore[arg-type]
    run = tmp_path / "p" / "t"
    saved = torch.load(run / "latest.pt", weights_only=False)
    assert saved["iter"] == 2 and isinstance(saved["infos"]["env_levels"], np.ndarray)
    assert json.loads((run / "config.json").read_text())["env"]["arrays"] == "torch"
    train_student(StudentArgs(run_name="s", teacher=run, iterations=2, **common))  # type: ignore[arg-type]
    assert (tmp_path / "p" / "s" / "latest.pt").is_file()
    with pytest.raises(SystemExit, match="--device cuda needs --backend warp"):
        train_teacher(TeacherArgs(run_name="c", iterations=1, device="cuda", **common))  # type: ignore[arg-type]
