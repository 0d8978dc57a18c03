"""Locomotion env (rsl-rl VecEnv), trajectory generator and leg IK."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from lab.envs.locomotion.config import make_env_config
from lab.envs.locomotion.env import LocomotionEnv
from lab.envs.locomotion.gait import LegGeometry, leg_fk, leg_ik, swing_height
from lab.robot import build_alma
from lab.robot import constants as C
from lab.robot.mujoco_model import build_mujoco

EXPECTED_DIMS = {
    "proprio": 64,
    "height_scan": 76,
    "wrench": 39,
    "privileged": 46,
    "height_scan_noisy": 76,
    "wrench_noisy": 39,
    "decoder_targets": 8,
}


def _env(n: int = 3, mode: str = "grid", **kw) -> LocomotionEnv:
    cfg = make_env_config(num_envs=n, seed=kw.pop("seed", 0), **kw)
    cfg.terrain.mode = mode
    cfg.terrain.kinds = ("flat", "rough")
    cfg.terrain.num_rows = 2
    cfg.terrain.tile_size = 4.0
    return LocomotionEnv(cfg)


@pytest.mark.parametrize("arm", ["none", "heavy"])
def test_leg_ik_inverts_mujoco_kinematics(arm):
    model = build_mujoco(build_alma(arm))
    geo = LegGeometry.from_model(model)
    rng = np.random.default_rng(0)
    nominal = np.concatenate([C.NOMINAL_LEG_Q[leg] for leg in C.LEGS])
    q = nominal + rng.uniform(-0.4, 0.4, (50, 12))
    feet = leg_fk(geo, q)
    data = mujoco.MjData(model)
    for k in range(10):
        data.qpos[:] = 0.0
        data.qpos[3] = 1.0
        data.qpos[7:19] = q[k]
        mujoco.mj_kinematics(model, data)
        mj = np.array([data.geom_xpos[model.geom(f"{leg}_foot").id] for leg in C.LEGS])
        np.testing.assert_allclose(feet[k], mj, atol=1e-9)
    np.testing.assert_allclose(leg_ik(geo, feet), q, atol=1e-9)
    # unreachable targets are projected, never NaN
    far = feet.copy()
    far[:, :, 2] -= 1.0
    assert np.all(np.isfinite(leg_ik(geo, far)))


def test_swing_profile_is_continuous_and_bounded():
    phase = np.linspace(-np.pi, np.pi, 20001)
    z = swing_height(phase, 0.12)
    assert z.min() == 0.0 and z.max() == pytest.approx(0.12, abs=1e-6)
    assert np.max(np.abs(np.diff(z))) < 1e-4  # no jumps
    assert np.all(z[phase <= 0.0] == 0.0)
    assert swing_height(np.array([np.pi / 2]), 0.12)[0] == pytest.approx(0.12)


def test_env_builds_resets_steps_with_declared_shapes():
    env = _env(4)
    obs = env.get_observations()
    assert {k: v.shape[-1] for k, v in obs.items()} == EXPECTED_DIMS
    for _ in range(30):
        obs, rew, dones, extras = env.step(torch.randn(4, 16) * 0.5)
        assert rew.shape == (4,) and dones.shape == (4,)
        assert torch.isfinite(rew).all()
        assert extras["time_outs"].shape == (4,)
        for k in EXPECTED_DIMS:
            v = obs[k]
            assert isinstance(v, torch.Tensor)
            assert v.shape == (4, EXPECTED_DIMS[k]) and torch.isfinite(v).all(), k
    layout = env.observation_layout()
    assert sum(w for _, w in layout["wrench"]) == 39
    assert layout["wrench"][0][0] == "wrench_prediction"


def test_resets_only_finished_envs():
    env = _env(3, mode="plane")
    for _ in range(5):
        env.step(torch.zeros(3, 16))
    env._qpos[0, 2] = 0.1  # env 0 below the termination height
    _, _, dones, extras = env.step(torch.zeros(3, 16))
    assert dones.tolist() == [True, False, False]
    assert not bool(extras["time_outs"][0])
    assert env.episode_length_buf.tolist() == [0, 6, 6]
    assert env._qpos[0, 2] == pytest.approx(C.SPAWN_BASE_HEIGHT)  # respawned


def test_time_outs_are_reported():
    env = _env(2, mode="plane", episode_length_s=0.1)  # 5 policy steps
    outs = []
    for _ in range(5):
        _, _, dones, extras = env.step(torch.zeros(2, 16))
        outs.append(bool(extras["time_outs"][0]))
    assert outs == [False, False, False, False, True] and bool(dones[0])


def test_predicted_wrench_is_the_wrench_applied_next_step():
    env = _env(3, mode="plane")
    env.cfg.wrench.unobserved = False
    env.gen = type(env.gen)(
        type(env.wrench_cfg)(**{**env.wrench_cfg.__dict__, "unobserved_enabled": False}),
        3,
        np.random.default_rng(1),
    )
    env.gen.reset()
    for _ in range(10):
        env.step(torch.zeros(3, 16))
        inp = env._last_inputs
        pred0_w = np.einsum("nij,nj->ni", inp.state.R_wb, inp.wrench_pred_b[:, 0, 0:3])
        env.step(torch.zeros(3, 16))
        applied = env.external_wrench_w[:, 0:3]
        np.testing.assert_allclose(applied, pred0_w, atol=1e-9)
        # xfrc_applied holds the same force (at the COM)
        np.testing.assert_allclose(env._xfrc[:, env.idx.base_body, 0:3], pred0_w, atol=1e-9)
    # later horizons differ from w_0 in general (the sequence is not constant)
    assert np.abs(inp.wrench_pred_b[:, 4] - inp.wrench_pred_b[:, 0]).max() > 1e-3


def test_determinism_by_seed():
    def roll(seed):
        env = _env(2, mode="plane", seed=seed)
        torch.manual_seed(0)
        out = []
        for _ in range(15):
            obs, _, _, _ = env.step(torch.randn(2, 16) * 0.3)
            out.append(obs["privileged"].clone())
        return torch.stack(out)

    a, b, c = roll(3), roll(3), roll(4)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def test_ppo_smoke_two_iterations(tmp_path):
    from rsl_rl.runners import OnPolicyRunner

    from lab.learning.teacher import teacher_train_cfg

    torch.manual_seed(0)
    env = _env(4, mode="plane")
    cfg = teacher_train_cfg(wrench_obs=True, num_steps_per_env=8, hidden=(32, 32))
    runner = OnPolicyRunner(env, cfg, log_dir=None, device="cpu")
    before = [p.clone() for p in runner.alg.get_policy().parameters()]
    runner.learn(num_learning_iterations=2)
    after = list(runner.alg.get_policy().parameters())
    assert any(not torch.equal(x, y) for x, y in zip(before, after, strict=True))
    policy = runner.get_inference_policy()
    act = policy(env.get_observations())
    assert act.shape == (4, 16) and torch.isfinite(act).all()
    # the no-wrench teacher's actor does not read the wrench group
    cfg2 = teacher_train_cfg(wrench_obs=False, num_steps_per_env=8, hidden=(32, 32))
    assert "wrench" not in cfg2["obs_groups"]["actor"] and "wrench" in cfg2["obs_groups"]["critic"]


def test_single_robot_controller_computes_the_env_observations():
    """The app/experiments path (one MjData) yields the training env's observations."""
    from lab.control.locomotion import LocomotionController, LocomotionInputs

    env = _env(1, mode="plane", play=True)
    for _ in range(7):
        env.step(torch.randn(1, 16) * 0.3)
    model = env.batch.get_model(0)
    data = env.batch.get_data(0)
    mujoco.mj_forward(model, data)
    ctrl = LocomotionController(model, env.desc, policy=None, env_cfg=env.cfg)
    ctrl.tg.phase[:] = env.tg.phase
    ctrl.tg.frequency[:] = env.tg.frequency
    ctrl.action[:], ctrl.prev_action[:] = env.action, env.prev_action
    inp = LocomotionInputs(env.command[0].copy(), env._last_inputs.wrench_pred_b[0].copy())
    mine = ctrl.observations(data, inp)
    ref = env.get_observations()
    for group in ("proprio", "height_scan", "wrench"):
        torch.testing.assert_close(mine[group], ref[group], atol=1e-5, rtol=0)


@pytest.mark.parametrize("arm", ["heavy", "long"])
def test_controller_runs_on_the_full_alma_model(arm):
    from lab.control.locomotion import LocomotionController, LocomotionInputs

    desc = build_alma(arm)
    model = build_mujoco(desc)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("stand").id)
    mujoco.mj_forward(model, data)
    gen = torch.Generator().manual_seed(0)
    actor = torch.nn.Linear(EXPECTED_DIMS["proprio"], 16)

    def policy(obs):
        return 0.1 * actor(obs["proprio"]) + 0.0 * torch.randn(1, 16, generator=gen)

    ctrl = LocomotionController(model, desc, policy)
    inp = LocomotionInputs(np.array([0.2, 0.0, 0.0]), np.zeros((5, 6)))
    obs = ctrl.observations(data, inp)
    assert {k: v.shape[-1] for k, v in obs.items()} == EXPECTED_DIMS
    for _ in range(10):
        a = ctrl.step(data, inp)
        for _ in range(4):
            mujoco.mj_step(model, data)
    assert a.shape == (16,) and np.all(np.isfinite(data.qpos))
    # a broken policy output is replaced by zeros instead of reaching the motors
    ctrl.set_policy(lambda obs: torch.full((1, 16), float("nan")))
    assert np.all(ctrl.step(data, inp) == 0.0)


def test_wrench_curriculum_moves_with_falls_and_bounds_the_episode_scale():
    env = _env(4, mode="plane")
    w = env.cfg.wrench
    np.testing.assert_allclose(env.wrench_level, w.curriculum_start)
    assert np.all(env.wrench_scale <= w.curriculum_start + 1e-12)
    ids = np.arange(4)
    fell = np.array([True, False, False, False])
    env._episode_len[:] = env.max_episode_length
    env._tracking_sum[:] = env.max_episode_length * np.array([0.0, 0.9, 0.9, 0.1])
    env._update_curriculum(ids, fell)
    # 0 fell (stays at the floor), 1-2 tracked to the end (up), 3 stood still (unchanged)
    start, step = w.curriculum_start, w.curriculum_step
    np.testing.assert_allclose(env.wrench_level, [start, start + step, start + step, start])
    for _ in range(20):  # saturates at the full range
        env._update_curriculum(ids, fell)
    np.testing.assert_allclose(env.wrench_level, [start, 1.0, 1.0, start])
    env._reset_envs(ids)
    assert np.all(env.wrench_scale[0] <= start + 1e-12) and np.all(env.wrench_scale <= 1.0)
    # evaluation configs draw from the full range at once
    cfg = make_env_config(num_envs=2, play=True)
    cfg.terrain.mode = "plane"
    np.testing.assert_allclose(LocomotionEnv(cfg).wrench_level, 1.0)


def test_step_pushes_schedule_announced_horizontal_steps():
    from lab.envs.locomotion.pushes import StepPushes

    n, dt = 400, 0.02
    p = StepPushes(n, 1.0, (50.0, 100.0), (0.5, 1.0), (1.0, 2.0), np.random.default_rng(0))
    scale = np.linspace(0.5, 1.0, n)
    t = np.zeros(n)
    seen = np.zeros(n, dtype=bool)
    for _ in range(250):
        prev_start, prev_end = p.start.copy(), p.end.copy()
        p.step(t, dt, scale)
        new = p.start != prev_start
        # a new push starts 1-2 s ahead, only where none was pending or acting
        assert np.all((p.start[new] - t[new] >= 1.0) & (p.start[new] - t[new] <= 2.0))
        assert np.all(t[new] >= prev_end[new])
        seen |= new
        t = t + dt
    assert seen.mean() > 0.95  # rate 1/s over 5 s
    d = p.end - p.start
    assert np.all((d[np.isfinite(d)] >= 0.5) & (d[np.isfinite(d)] <= 1.0))
    mag = np.linalg.norm(p.force, axis=1)
    on = np.isfinite(p.start)
    assert np.all(p.force[:, 2] == 0.0)
    assert np.all((mag[on] >= 50.0 * scale[on] - 1e-9) & (mag[on] <= 100.0 * scale[on] + 1e-9))
    w = p.wrench_world(np.where(on, 0.5 * (p.start + np.where(on, p.end, 0.0)), 0.0))
    np.testing.assert_allclose(w[on, 0:3], p.force[on])
    assert np.all(p.wrench_world(p.end)[on] == 0.0)
    p.reset(np.arange(n))
    assert np.all(p.wrench_world(t) == 0.0)
    with pytest.raises(ValueError, match="step_push_force"):
        StepPushes(2, 1.0, (100.0, 50.0), (0.5, 1.0), (1.0, 2.0), np.random.default_rng(0))
    with pytest.raises(ValueError, match="rate"):
        StepPushes(2, -1.0, (0.0, 50.0), (0.5, 1.0), (1.0, 2.0), np.random.default_rng(0))


def test_step_push_is_predicted_before_it_acts():
    """With only the pushes on, the 0.8 s prediction equals the wrench applied 0.8 s later
    (40 policy steps), and the pushes do reach the base."""
    cfg = make_env_config(num_envs=4, seed=3)
    cfg.terrain.mode = "plane"
    cfg.wrench.observed = False
    cfg.wrench.unobserved = False
    cfg.wrench.curriculum = False
    cfg.wrench.step_pushes = 2.0
    cfg.wrench.step_push_force = (30.0, 60.0)  # the bare trajectory generator stands this
    cfg.deterministic_spawn = True
    cfg.randomization.enabled = False
    env = LocomotionEnv(cfg)
    preds, applied = [], []
    for _ in range(120):
        env.step(torch.zeros(4, 16))
        inp = env._last_inputs
        preds.append(np.einsum("nij,nj->ni", inp.state.R_wb, inp.wrench_pred_b[:, 4, 0:3]))
        applied.append(env.external_wrench_w[:, 0:3].copy())
    preds, applied = np.array(preds), np.array(applied)
    assert env._episode_len.min() == 120  # no resets
    # the prediction made after step k (for t_k + 0.8 s) is applied during step k + 41
    np.testing.assert_allclose(preds[:-41], applied[41:], atol=1e-9)
    assert np.abs(applied).max() > 30.0


def test_added_base_inertia_is_drawn_per_episode_about_the_base_axes():
    added = np.array([2.0, 3.0, 4.0])  # kg m^2 about roll, pitch, yaw
    env = _env(64, mode="plane")
    b = env.idx.base_body
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, env.model.body_iquat[b])
    R = R.reshape(3, 3)

    def base_frame_diag(principal: np.ndarray) -> np.ndarray:
        return np.einsum("ij,nj,ij->ni", R, principal, R)  # diag(R diag(I) R^T)

    i0 = base_frame_diag(env.model.body_inertia[b][None])[0]
    np.testing.assert_allclose(
        base_frame_diag(env.randomization.inertia[:, b]), np.tile(i0, (64, 1))
    )

    env.cfg.randomization.base_inertia_add = tuple(added)
    env._reset_envs(np.arange(64))
    extra = base_frame_diag(env.randomization.inertia[:, b]) - i0
    # U(0, added) per axis; the base's principal axes are 2 deg off its own, so an axis
    # takes up to 0.2 % of another's draw
    assert np.all(extra >= -1e-9) and np.all(extra <= added * 1.002 + 1e-9)
    assert np.all(extra.max(axis=0) > 0.85 * added) and np.all(extra.min(axis=0) < 0.15 * added)
    assert abs(np.corrcoef(extra[:, 0], extra[:, 2])[0, 1]) < 0.5  # independent per axis


def test_base_inertia_out_of_range_is_an_error_that_names_the_range():
    from lab.envs.locomotion.config import (
        BASE_INERTIA_MAX,
        RandomizationConfig,
        check_base_inertia,
        env_config_from_dict,
        make_env_config,
    )

    assert check_base_inertia((1, 2, BASE_INERTIA_MAX)) == (1.0, 2.0, BASE_INERTIA_MAX)
    for bad in ((-1.0, 0.0, 0.0), (0.0, 0.0, BASE_INERTIA_MAX + 0.1), (1.0, 1.0)):
        with pytest.raises(ValueError, match=r"three values in \[0, 20\] kg m\^2"):
            RandomizationConfig(base_inertia_add=bad)  # type: ignore[arg-type]
    # a recorded configuration with a bad value is refused when it is read back
    d = make_env_config().to_dict()
    d["randomization"]["base_inertia_add"] = [0.0, -2.0, 0.0]
    with pytest.raises(ValueError, match="base inertia"):
        env_config_from_dict(d)
