"""The locomotion terms on torch tensors compute what they compute on numpy arrays.

One code for both (``lab.arrays``): the state, every observation and reward term, the leg
kinematics and the terrain lookups are evaluated on a rolled-out env's numpy arrays and on
the same values as float64 torch tensors (CPU), and must agree to float64 rounding.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
import torch

from lab.envs.locomotion import rewards as R
from lab.envs.locomotion.config import make_env_config
from lab.envs.locomotion.env import LocomotionEnv
from lab.envs.locomotion.gait import leg_fk, leg_ik, swing_height, wrap_phase
from lab.envs.locomotion.observations import TERMS, FlatGround, TermInputs, compute_group
from lab.envs.locomotion.state import LocoState, state_from_arrays

# float64: numpy and torch may differ in the last bit of sin, exp, arctan2 and in the
# order of a sum's additions
ATOL, RTOL = 1e-12, 1e-13


def _to_torch(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return torch.from_numpy(x.copy())
    return x


def _state_torch(s: LocoState) -> LocoState:
    return LocoState(**{f.name: _to_torch(getattr(s, f.name)) for f in dataclasses.fields(s)})


def _inputs_torch(inp: TermInputs) -> TermInputs:
    fields = {f.name: _to_torch(getattr(inp, f.name)) for f in dataclasses.fields(inp)}
    fields["state"] = _state_torch(inp.state)
    fields["rng"] = torch.Generator().manual_seed(0)
    return TermInputs(**fields)


def _close(a, b, what: str) -> None:
    assert isinstance(b, torch.Tensor), (what, type(b))
    assert b.shape == a.shape, (what, a.shape, b.shape)
    if a.dtype == bool:
        assert np.array_equal(a, b.numpy()), what
    else:
        np.testing.assert_allclose(b.numpy(), a, rtol=RTOL, atol=ATOL, err_msg=what)


@pytest.fixture(scope="module")
def env() -> LocomotionEnv:
    cfg = make_env_config(num_envs=12, seed=5)
    cfg.terrain.kinds = ("rough", "stairs")
    cfg.terrain.num_rows = 3
    cfg.terrain.tile_size = 4.0
    cfg.wrench.curriculum = False  # the full wrench: non-zero predictions and coefficients
    env = LocomotionEnv(cfg)
    rng = np.random.default_rng(1)
    for _ in range(30):  # off the spawn pose: walking, contacts, tilted bases
        env.step(torch.from_numpy(rng.normal(size=(12, 16)).astype(np.float32)))
    return env


def test_the_state_from_tensors_is_the_state_from_arrays(env):
    arrays = (env._qpos, env._qvel, env._act_force, env._cfrc_ext, env._xfrc)
    s_np = state_from_arrays(env.idx, *arrays)
    s_t = state_from_arrays(env.idx, *(torch.from_numpy(a.copy()) for a in arrays))
    for f in dataclasses.fields(LocoState):
        if f.name != "extras":
            _close(getattr(s_np, f.name), getattr(s_t, f.name), f.name)
    _close(s_np.foot_contact, s_t.foot_contact, "foot_contact")
    _close(s_np.yaw, s_t.yaw, "yaw")
    assert s_np.foot_contact.any() and s_np.body_contact.dtype == bool


def test_every_observation_term_and_group_agrees_on_tensors(env):
    inp = env._term_inputs(env._state())
    inp = dataclasses.replace(inp, noise={})  # the noise draws differ by generator
    inp_t = _inputs_torch(inp)
    for name, fn in TERMS.items():
        _close(fn(inp), fn(inp_t), name)
    for group, terms in env.cfg.observations.groups.items():
        g = compute_group(inp_t, terms)
        assert g.dtype == torch.float32
        _close(compute_group(inp, terms), g, group)
    # a varied state, not a trivial one: scan heights, wrench and contacts are non-zero
    assert np.ptp(TERMS["foot_scan"](inp)) > 0.05
    assert np.abs(TERMS["wrench_prediction"](inp)).max() > 0.1


def test_noisy_terms_on_tensors_draw_from_the_torch_generator(env):
    inp = env._term_inputs(env._state())
    inp_t = _inputs_torch(inp)
    clean = _inputs_torch(dataclasses.replace(inp, noise={}))
    for name, key in (("joint_vel", "joint_vel"), ("foot_scan_noisy", "scan")):
        amp = inp.noise[key] * (0.05 if name == "joint_vel" else 1.0)
        d = (TERMS[name](inp_t) - TERMS[name](clean)).abs()
        assert 0.3 * amp < float(d.max()) <= amp + ATOL, (name, float(d.max()), amp)
    inp_t.rng.manual_seed(3)
    a = TERMS["joint_vel"](inp_t)
    inp_t.rng.manual_seed(3)
    assert torch.equal(a, TERMS["joint_vel"](inp_t))  # determinism by seed


def test_every_reward_term_agrees_on_tensors(env):
    inp = dataclasses.replace(env._term_inputs(env._state()), noise={})
    rng = np.random.default_rng(2)
    prev_qd = inp.state.qd + rng.normal(size=inp.state.qd.shape)
    foot_vel = rng.normal(size=(env.num_envs, 4, 3))
    terminated = rng.random(env.num_envs) < 0.3
    r_np = R.RewardInputs(inp, prev_qd, foot_vel, terminated, env.dt)
    t_prev_qd, t_foot_vel, t_term = (torch.from_numpy(a) for a in (prev_qd, foot_vel, terminated))
    r_t = R.RewardInputs(_inputs_torch(inp), t_prev_qd, t_foot_vel, t_term, env.dt)
    for name, fn in R.TERMS.items():
        _close(fn(r_np), fn(r_t), name)


def test_the_standing_rate_penalty_counts_standing_commands_only(env):
    """ang_vel_xy_standing is ang_vel_xy where |command| < 0.05 and zero elsewhere."""
    inp = dataclasses.replace(env._term_inputs(env._state()), noise={})
    n = env.num_envs
    command = np.zeros((n, 3))
    command[1::2] = [0.3, 0.0, 0.0]  # walking
    command[2::4] = [0.0, 0.02, 0.03]  # standing, inside the 0.05 norm
    inp = dataclasses.replace(inp, command=command)
    r = R.RewardInputs(inp, inp.state.qd, np.zeros((n, 4, 3)), np.zeros(n, bool), env.dt)
    full, standing = R.ang_vel_xy(r), R.ang_vel_xy_standing(r)
    walking = np.linalg.norm(command, axis=-1) >= R.STANDING_COMMAND
    assert walking.any() and (~walking).any()
    assert np.all(full[~walking] > 0.0)
    np.testing.assert_allclose(standing[~walking], full[~walking], rtol=1e-12)
    np.testing.assert_array_equal(standing[walking], 0.0)


def test_the_terminations_agree_on_tensors(env):
    from lab.envs.locomotion.terminations import terminated

    s = env._state()
    qpos = env._qpos.copy()
    qpos[0, 7] = np.nan  # one simulation blew up
    s.base_pos_w[1, 2] = -1.0  # one sank below the ground
    cfg = env.cfg
    args = (cfg.termination_tilt_deg, cfg.termination_height)
    want = terminated(s, qpos, env.terrain, *args)
    got = terminated(_state_torch(s), torch.from_numpy(qpos), env.terrain, *args)
    _close(want, got, "terminated")
    assert want[0] and want[1]
    # the bounds do what they say: no tilt allowed ends every (non-level) episode; no
    # tilt or height bound leaves the base contacts alone
    assert terminated(s, env._qpos, env.terrain, 0.0, -10.0).all()
    assert np.array_equal(terminated(s, env._qpos, env.terrain, 180.0, -10.0), s.base_contact)


def test_kinematics_and_terrain_agree_on_tensors(env):
    rng = np.random.default_rng(4)
    q = env._qpos[:, env.layout.leg_q] + rng.normal(scale=0.2, size=(env.num_envs, 12))
    feet = leg_fk(env.idx.geometry, q)
    _close(feet, leg_fk(env.idx.geometry, torch.from_numpy(q)), "leg_fk")
    _close(leg_ik(env.idx.geometry, feet), leg_ik(env.idx.geometry, torch.from_numpy(feet)), "ik")
    phase = rng.uniform(-4.0, 4.0, (env.num_envs, 4))
    _close(swing_height(phase, 0.12), swing_height(torch.from_numpy(phase), 0.12), "swing")
    _close(wrap_phase(phase), wrap_phase(torch.from_numpy(phase)), "wrap_phase")
    (x0, x1), (y0, y1) = env.terrain.bounds_xy
    xy = np.stack([rng.uniform(x0 - 1, x1 + 1, 500), rng.uniform(y0 - 1, y1 + 1, 500)], -1)
    for terrain in (env.terrain, FlatGround(0.3)):
        for fn in ("height_at", "normal_at"):
            want = getattr(terrain, fn)(xy)
            _close(want, getattr(terrain, fn)(torch.from_numpy(xy)), fn)
    assert np.ptp(env.terrain.height_at(xy)) > 0.1


def test_the_trajectory_generator_steps_alike_on_tensors(env):
    from lab.envs.locomotion.gait import TrajectoryGenerator

    n, cfg, geo = env.num_envs, env.cfg.gait, env.idx.geometry
    tg_np = TrajectoryGenerator(cfg, geo, n)
    tg_t = TrajectoryGenerator(cfg, geo, n, tensor_like=torch.zeros((), dtype=torch.float64))
    assert isinstance(tg_t.phase, torch.Tensor) and tg_t.phase.dtype == torch.float64
    rng = np.random.default_rng(6)
    offset = rng.uniform(-np.pi, np.pi, n)
    ids = np.arange(0, n, 2)
    tg_np.reset(ids, offset[ids])
    tg_t.reset(torch.from_numpy(ids), torch.from_numpy(offset[ids]))
    for k in range(25):
        a = rng.normal(size=(n, 16)) * 2.0
        q_np = tg_np.step(a, env.dt)
        _close(q_np, tg_t.step(torch.from_numpy(a), env.dt), f"joint targets, step {k}")
    _close(tg_np.phase, tg_t.phase, "phase")
    _close(tg_np.frequency, tg_t.frequency, "frequency")
    assert np.ptp(tg_np.frequency) > 0.3  # the actions moved the frequencies apart


def test_the_wrench_generator_on_tensors_follows_the_same_equations():
    from lab.wrench import WrenchGeneratorConfig, WrenchSequenceGenerator

    n = 64
    cfg = WrenchGeneratorConfig(beta_range=(0.0, 0.0), force_noise_std=0.0, torque_noise_std=0.0)
    ref = torch.zeros((), dtype=torch.float64)
    g_np = WrenchSequenceGenerator(cfg, n, np.random.default_rng(0))
    g_t = WrenchSequenceGenerator(cfg, n, np.random.default_rng(0), tensor_like=ref)
    # the same knots and coefficients in both: with beta = 0 and no noise the rest is exact
    for name in ("_knots_world", "_beta", "_force_coeff", "_torque_coeff"):
        getattr(g_t, name)[...] = torch.from_numpy(getattr(g_np, name))
    rng = np.random.default_rng(1)
    R = np.stack([np.linalg.qr(rng.normal(size=(3, 3)))[0] for _ in range(n)])
    R *= np.sign(np.linalg.det(R))[:, None, None]  # proper rotations
    acc, alpha = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    for _ in range(40):
        g_np.step()
        g_t.step()
    _close(g_np.observed_world, g_t.observed_world, "observed")
    _close(g_np.predictions_world(), g_t.predictions_world(), "predictions")
    _close(g_np.predictions_base(R), g_t.predictions_base(torch.from_numpy(R)), "base frame")
    t_args = (torch.from_numpy(R), torch.from_numpy(acc), torch.from_numpy(alpha))
    _close(g_np.unobserved_world(R, acc, alpha), g_t.unobserved_world(*t_args), "unobserved")
    assert np.abs(g_np.unobserved_world(R, acc, alpha)).max() > 1.0


def test_the_wrench_generator_on_tensors_draws_its_distribution_and_resumes():
    from lab.wrench import WrenchGeneratorConfig, WrenchSequenceGenerator

    n, cfg = 4000, WrenchGeneratorConfig()
    g = WrenchSequenceGenerator(cfg, n, np.random.default_rng(0), tensor_like=torch.zeros(()))
    assert g.knots_world.dtype == torch.float32  # the tensor_like's dtype
    lo, hi = torch.tensor(cfg.w_min), torch.tensor(cfg.w_max)
    k = g.knots_world
    assert bool(((k >= lo) & (k <= hi)).all())
    # U(w_min, w_max): the knots' mean is the range's middle (4000 x 3 draws per dimension)
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    assert bool(((k.mean(dim=(0, 1)) - mid).abs() < 0.05 * half).all())
    # v_force uniform in volume in its ball: |v| <= r and E|v| = 3 r / 4
    r = g.force_coeff.norm(dim=-1)
    assert float(r.max()) <= cfg.force_coeff_radius + 1e-5
    assert abs(float(r.mean()) / cfg.force_coeff_radius - 0.75) < 0.02
    # the last knot moves by at most beta h per step
    before = g.knots_world[:, 2].clone()
    g.step()
    step = (g.knots_world[:, 2] - before).abs()
    bound = g.beta[:, None] * torch.as_tensor(cfg.half_range, dtype=torch.float32)
    assert bool((step <= bound + 1e-4).all()) and float(step.max()) > 0.0
    # a saved state resumes the same numbers, random streams included
    saved = g.state_dict()
    g.step()
    want = (g.observed_world, g.unobserved_base(torch.ones(n, 3), torch.ones(n, 3)))
    g.load_state_dict(saved)
    g.step()
    assert torch.equal(want[0], g.observed_world)
    assert torch.equal(want[1], g.unobserved_base(torch.ones(n, 3), torch.ones(n, 3)))


@pytest.mark.parametrize("xp", ["numpy", "torch"])
def test_step_pushes_schedule_the_same_law_on_both(xp):
    from lab.arrays import to_numpy
    from lab.envs.locomotion.pushes import StepPushes

    n, dt = 500, 0.02
    ranges = ((30.0, 250.0), (0.5, 1.5), (1.0, 2.0))
    if xp == "torch":
        ref = torch.zeros((), dtype=torch.float64)
        p = StepPushes(n, 2.0, *ranges, torch.Generator().manual_seed(0), tensor_like=ref)
        arr = torch.from_numpy
    else:
        p = StepPushes(n, 2.0, *ranges, np.random.default_rng(0))
        arr = np.asarray
    scale = np.linspace(0.2, 1.0, n)
    t = 0.0
    seen = np.zeros(n, bool)
    for _ in range(50):  # 1 s: a push is scheduled at 2 per second, starting 1-2 s ahead
        p.step(arr(np.full(n, t)), dt, arr(scale))
        t += dt
        start, end, f = to_numpy(p.start), to_numpy(p.end), to_numpy(p.force)
        new = np.isfinite(start) & ~seen
        seen |= new
        assert np.all(start[new] - (t - dt) >= ranges[2][0] - 1e-9)
        assert np.all(start[new] - (t - dt) <= ranges[2][1] + 1e-9)
    d = end[seen] - start[seen]
    assert d.min() >= ranges[1][0] - 1e-9 and d.max() <= ranges[1][1] + 1e-9
    mag = np.linalg.norm(f[seen], axis=-1)
    assert np.all(f[seen, 2] == 0.0)  # horizontal
    assert np.all(mag >= ranges[0][0] * scale[seen] - 1e-9)
    assert np.all(mag <= ranges[0][1] * scale[seen] + 1e-9)
    assert 0.75 < seen.mean() < 0.95  # 1 - exp(-2 * 1 s) = 0.86 of the robots
    # the wrench acts exactly between onset and end
    i = int(np.flatnonzero(seen)[0])
    for when, on in ((start[i] - 1e-3, False), (start[i] + 1e-3, True), (end[i], False)):
        w = to_numpy(p.wrench_world(arr(np.full(n, when))))[i]
        assert np.allclose(w[0:3], f[i] if on else 0.0) and np.all(w[3:] == 0.0)


def test_no_term_reaches_for_host_memory_on_a_device(env):
    """The terms on tensors of torch's "meta" device (shapes, no data): a CPU tensor would
    quietly take a numpy operand or index, a device tensor does not, and neither does a
    meta one. So every host array left in a term fails here as it would on CUDA."""
    from lab.envs.locomotion.terminations import terminated

    def meta(x: Any) -> Any:
        if isinstance(x, np.ndarray) and x.dtype != bool:
            return torch.empty(x.shape, dtype=torch.float32, device="meta")
        if isinstance(x, np.ndarray):
            return torch.empty(x.shape, dtype=torch.bool, device="meta")
        return x

    arrays = (env._qpos, env._qvel, env._act_force, env._cfrc_ext, env._xfrc)
    s = state_from_arrays(env.idx, *(meta(a) for a in arrays))
    assert s.foot_pos_w.device.type == "meta" and s.foot_pos_w.shape == (12, 4, 3)
    inp = dataclasses.replace(env._term_inputs(env._state()), noise={})
    fields = {f.name: meta(getattr(inp, f.name)) for f in dataclasses.fields(inp)}
    inp_m = TermInputs(**{**fields, "state": s})
    for name, fn in TERMS.items():
        out = fn(inp_m)
        assert out.device.type == "meta" and out.shape[0] == 12, name
    rew = R.RewardInputs(inp_m, meta(inp.state.qd), meta(np.zeros((12, 4, 3))),
                         meta(np.zeros(12, bool)), env.dt)  # fmt: skip
    for name, fn in R.TERMS.items():
        assert fn(rew).shape == (12,), name
    cfg = env.cfg
    done = terminated(s, meta(env._qpos), env.terrain, cfg.termination_tilt_deg, 0.25)
    assert done.device.type == "meta" and done.shape == (12,)
