"""Tests of ``lab.wrench``: the wrench sequence generator (paper Sec. III-C, eq. 4-6).

Several tests compare the generator with bounds derived from a per-dimension linear model
of its knots, :class:`_KnotModel` (derived here, independently of the implementation):

    x_n = (k0, k1, k2)_n,   x_{n+1} = A x_n + e2 delta_n,   A = [l(dt); l(1 + dt); e2],

with ``l`` the Lagrange basis of the knots at s = 0, 1, 2 and ``delta_n`` the clipped
increment of the last knot, ``|delta_n| <= beta h`` (h = half range). Every knot value that
enters the model directly lies in [w_min, w_max]: the three knots at reset (eq. 4) and every
later last knot (clipped). See the individual helpers for the bounds.
"""

from __future__ import annotations

import dataclasses
import pickle

import mujoco
import numpy as np
import pytest

from lab.wrench import (
    DEFAULT_BETA_RANGE,
    DEFAULT_W_MAX,
    DEFAULT_W_MIN,
    WrenchGeneratorConfig,
    WrenchSequenceGenerator,
    lagrange_basis,
    rotate_wrench,
    sample_in_ball,
    wrench_base_to_world,
    wrench_to_com,
    wrench_world_to_base,
)

DT = 0.02
HORIZONS = (0.0, 0.2, 0.4, 0.6, 0.8)
W_MIN = np.array(DEFAULT_W_MIN)
W_MAX = np.array(DEFAULT_W_MAX)
RANGE = W_MAX - W_MIN  # (6,)
HALF = 0.5 * RANGE  # (6,) h of eq. 5
MID = 0.5 * (W_MAX + W_MIN)  # (6,)


def _cfg(**overrides: object) -> WrenchGeneratorConfig:
    return dataclasses.replace(WrenchGeneratorConfig(), **overrides)  # type: ignore[arg-type]


def _quiet_cfg(**overrides: object) -> WrenchGeneratorConfig:
    """Default config with the unobserved noise switched off."""
    return _cfg(force_noise_std=0.0, torque_noise_std=0.0, **overrides)


def _rotations(rng: np.random.Generator, num: int) -> np.ndarray:
    """(num, 3, 3) random rotations (QR of a Gaussian matrix, det fixed to +1)."""
    q, r = np.linalg.qr(rng.standard_normal((num, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1.0
    return q


def _basis(s: float) -> np.ndarray:
    """Lagrange basis (3,) of the knots at s = 0, 1, 2, written out (test's own copy)."""
    return np.array([(s - 1.0) * (s - 2.0) / 2.0, -s * (s - 2.0), s * (s - 1.0) / 2.0])


class _KnotModel:
    """Exact linear model of one wrench dimension's knots (see module docstring).

    Quantities (all dimensionless, wrenches normalised by the half range h):
        h_i = e0 A^i e2   response of k0 to a unit last-knot increment i steps earlier
                          (the step response of the smoother; h_0 = 0, h_inf = 1).
        g_i = h_i - h_{i-1}   its effect on the per-step change Delta = k0_{n+1} - k0_n.
        a_n = e0 (A - I) A^n  effect of the reset knots x_0 on Delta_n (sums to 0).
    """

    def __init__(self, dt: float, n_max: int) -> None:
        A = np.zeros((3, 3))
        A[0], A[1], A[2, 2] = _basis(dt), _basis(1.0 + dt), 1.0
        self.A = A
        powers = [np.eye(3)]
        for _ in range(n_max + 2):
            powers.append(A @ powers[-1])
        P = np.array(powers)  # (n_max + 3, 3, 3)
        self.e0_An = P[:, 0, :]  # (n_max + 3, 3) e0 A^n
        self.h = P[:, 0, 2]  # (n_max + 3,)
        self.g = np.concatenate([[0.0], np.diff(self.h)])  # g_0 := 0
        self.a = self.e0_An[1:] - self.e0_An[:-1]  # (n_max + 2, 3)
        self._cs_abs_g = np.concatenate([[0.0], np.cumsum(np.abs(self.g))])  # sum_{i<k} |g_i|
        self._cs_tv_g = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(self.g)))])

    def step_change_bound(self, n: int, beta: np.ndarray) -> np.ndarray:
        """Bound on ``|k0_{n+1} - k0_n| / h``, ``n`` steps after a reset; (len(beta),).

        ``Delta_n = a_n x_0 + sum_{j<n} g_{n-j} delta_j``. Split the increments at lag M:
        the recent ones (lag < M) are bounded by ``|delta| <= beta h``; the older ones are
        summed by parts into last-knot LEVELS, which lie in [w_min, w_max], so, since the
        level coefficients sum to 0, they contribute at most ``h * sum |coeff|``:

            |Delta_n| / h <= min_M  L_n(M) + beta S(M),
            L_n(M) = |a_n0| + |a_n1| + |a_n2 - g_n| + sum_{i=M}^{n-1} |g_{i+1} - g_i| + |g_M|,
            S(M)   = sum_{i<M} |g_i|,                               (M = 1 .. n)
            and M = n + 1 (all increments): L = sum |a_n|, S = sum_{i<=n} |g_i|.

        Small beta favours M = n + 1; large beta favours the range (clip) bound.
        """
        a = self.a[n]
        Ms = np.arange(1, n + 1)
        L = (
            abs(a[0])
            + abs(a[1])
            + abs(a[2] - self.g[n])
            + (self._cs_tv_g[n] - self._cs_tv_g[Ms])
            + np.abs(self.g[Ms])
        )
        L = np.concatenate([L, [np.abs(a).sum()]])
        S = np.concatenate([self._cs_abs_g[Ms], [self._cs_abs_g[n + 1]]])
        return np.min(L[:, None] + S[:, None] * np.asarray(beta)[None, :], axis=0)

    def level_bound(self, n: int, beta: float) -> float:
        """Bound on ``|k0_n - mid| / h`` (the applied wrench's excursion), same method.

        ``k0_n = e0 A^n x_0 + sum_{j<n} h_{n-1-j} delta_j``; level coefficients sum to 1.
        """
        a = self.e0_An[n]
        if n == 0:
            return float(np.abs(a).sum())
        Ms = np.arange(1, n + 1)
        tv_h = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(self.h)))])
        L = (
            abs(a[0])
            + abs(a[1])
            + abs(a[2] - self.h[n - 1])
            + (tv_h[n - 1] - tv_h[Ms - 1])
            + np.abs(self.h[Ms - 1])
        )
        cs_abs_h = np.concatenate([[0.0], np.cumsum(np.abs(self.h))])
        L = np.concatenate([L, [np.abs(a).sum()]])
        S = np.concatenate([cs_abs_h[Ms - 1], [cs_abs_h[n]]])
        return float(np.min(L + beta * S))

    def refit_coeff(self, m: int) -> np.ndarray:
        """(3,) ``c_m = l(m dt) - e0 A^m``: with beta = 0 the error (prediction minus
        applied) of the prediction made now for m steps ahead is exactly ``c_m . x_n``
        (x_n = the knots now)."""
        return _basis(m * DT) - self.e0_An[m]


# ---------------------------------------------------------------------------- config


def test_defaults_cover_the_documented_envelope() -> None:
    cfg = WrenchGeneratorConfig()
    # the arm configurations' envelope documented in lab/wrench/ranges.py, plus 0
    envelope_lo = np.array([-59.0, -47.0, -140.0, -76.0, -50.0, -30.0])
    envelope_hi = np.array([49.0, 55.0, 0.0, 70.0, 104.0, 32.0])
    assert np.all(np.array(cfg.w_min) < envelope_lo) and np.all(np.array(cfg.w_max) > envelope_hi)
    assert cfg.beta_range == DEFAULT_BETA_RANGE == (0.0, 0.15)
    assert cfg.dt == DT and cfg.horizons == HORIZONS
    np.testing.assert_allclose(
        cfg.half_range, (np.array(cfg.w_max) - np.array(cfg.w_min)) / 2.0, rtol=0, atol=0
    )
    # numpy inputs are normalised to plain float tuples (hashable, printable configs)
    cfg2 = _cfg(w_min=np.array(DEFAULT_W_MIN), horizons=np.array([0.0, 0.5]))
    assert cfg2.w_min == cfg.w_min and cfg2.horizons == (0.0, 0.5)
    assert all(type(x) is float for x in cfg2.w_min)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"w_min": (0.0,) * 5}, r"w_min must be a 6-vector .* got shape \(5,\)"),
        ({"w_max": "big"}, r"w_max must be 6 numbers"),
        ({"w_min": (0, 0, 0, 0, 0, float("nan"))}, r"w_min must be finite"),
        (
            {"w_min": (-1, -1, 40, -1, -1, -1)},
            r"strictly below w_max in every dimension; violated in Fz \(w_min=40, w_max=20\)",
        ),
        ({"beta_range": (0.2, 0.1)}, r"0 <= beta_lo <= beta_hi <= 1; got \(0\.2, 0\.1\)"),
        ({"beta_range": (0.0, 1.5)}, r"0 <= beta_lo <= beta_hi <= 1"),
        ({"beta_range": (-0.1, 0.1)}, r"0 <= beta_lo <= beta_hi <= 1"),
        ({"beta_range": (0.1,)}, r"beta_range must be a pair"),
        ({"dt": 0.0}, r"dt must be in \(0, 1\) s"),
        ({"dt": 1.0}, r"dt must be in \(0, 1\) s"),
        ({"horizons": ()}, r"horizons must be a non-empty sequence of times in \[0, 2\] s"),
        ({"horizons": (0.0, 2.5)}, r"horizons must be a non-empty sequence of times in \[0, 2\]"),
        ({"horizons": (-0.1,)}, r"in \[0, 2\] s"),
        ({"force_coeff_radius": -1.0}, r"force_coeff_radius must be a finite number >= 0 \(kg\)"),
        ({"torque_coeff_radius": float("inf")}, r"torque_coeff_radius .* >= 0 \(kg m\^2\)"),
        ({"force_noise_std": -0.1}, r"force_noise_std must be a finite number >= 0 \(N\)"),
        ({"torque_noise_std": "x"}, r"torque_noise_std must be a finite number >= 0 \(Nm\)"),
        ({"observed_enabled": 1}, r"observed_enabled must be True or False; got 1"),
        ({"unobserved_enabled": "yes"}, r"unobserved_enabled must be True or False"),
    ],
)
def test_bad_config_raises_clear_errors(overrides: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        _cfg(**overrides)


def test_bad_generator_arguments_raise_clear_errors() -> None:
    cfg = WrenchGeneratorConfig()
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match=r"num_envs must be an integer >= 1; got 0"):
        WrenchSequenceGenerator(cfg, 0, rng)
    with pytest.raises(ValueError, match=r"num_envs must be an integer >= 1; got 2\.0"):
        WrenchSequenceGenerator(cfg, 2.0, rng)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"rng must be a seeded np\.random\.Generator"):
        WrenchSequenceGenerator(cfg, 2, np.random.RandomState(0))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"cfg must be a WrenchGeneratorConfig; got dict"):
        WrenchSequenceGenerator({}, 2, rng)  # type: ignore[arg-type]

    gen = WrenchSequenceGenerator(cfg, 4, rng)
    with pytest.raises(ValueError, match=r"env_ids must lie in \[0, 3\]; got min 0, max 4"):
        gen.reset(np.array([0, 4]))
    with pytest.raises(ValueError, match=r"env_ids must not contain duplicates"):
        gen.reset(np.array([1, 1]))
    with pytest.raises(ValueError, match=r"env_ids must be None, a 1-D integer array"):
        gen.reset(np.array([0.5]))
    with pytest.raises(ValueError, match=r"boolean env_ids mask must have shape \(4,\)"):
        gen.reset(np.array([True, False]))
    with pytest.raises(ValueError, match=r"R_world_base must have shape \(4, 3, 3\); got \(3, 3\)"):
        gen.predictions_base(np.eye(3))
    with pytest.raises(ValueError, match=r"horizons must be a non-empty 1-D array .* \[0, 2\] s"):
        gen.predictions_world([0.0, 3.0])
    with pytest.raises(ValueError, match=r"lin_acc_base must have shape \(4, 3\); got \(3,\)"):
        gen.unobserved_base(np.zeros(3), np.zeros((4, 3)))


# ---------------------------------------------------------------------------- quadratic


def test_lagrange_basis_interpolates_the_knots() -> None:
    np.testing.assert_array_equal(lagrange_basis([0.0, 1.0, 2.0]), np.eye(3))
    s = np.linspace(-1.0, 3.0, 41)
    np.testing.assert_allclose(lagrange_basis(s).sum(axis=-1), 1.0, atol=1e-14)
    # a quadratic is reproduced exactly from its values at 0, 1, 2
    quad = 3.0 - 2.0 * s + 0.5 * s**2
    knots = 3.0 - 2.0 * np.arange(3) + 0.5 * np.arange(3) ** 2
    np.testing.assert_allclose(lagrange_basis(s) @ knots, quad, atol=1e-12)
    assert lagrange_basis(np.zeros((2, 5))).shape == (2, 5, 3)


def test_reset_knots_and_beta_are_uniform_in_their_ranges() -> None:
    cfg = _cfg(beta_range=(0.05, 0.1))
    gen = WrenchSequenceGenerator(cfg, 4000, np.random.default_rng(3))
    knots = gen.knots_world  # (N, 3, 6)
    assert knots.shape == (4000, 3, 6)
    assert np.all(knots >= W_MIN) and np.all(knots <= W_MAX)
    u = (knots - W_MIN) / RANGE  # U(0, 1) under eq. 4: mean 1/2, var 1/12
    np.testing.assert_allclose(u.mean(axis=0), 0.5, atol=0.02)
    np.testing.assert_allclose(u.var(axis=0), 1.0 / 12.0, atol=0.006)
    beta = gen.beta
    assert beta.min() >= 0.05 and beta.max() <= 0.1
    assert abs(beta.mean() - 0.075) < 0.001


def test_last_knot_increment_is_zero_mean_uniform_within_beta_h() -> None:
    """Our reading of eq. 5: k2 <- clip(k2 + U(-beta h, beta h))."""
    beta = 0.1
    gen = WrenchSequenceGenerator(_cfg(beta_range=(beta, beta)), 5000, np.random.default_rng(4))
    k2_before = gen.knots_world[:, 2, :]
    gen.step()
    delta = gen.knots_world[:, 2, :] - k2_before  # (N, 6)
    inside = (k2_before > W_MIN + beta * HALF) & (k2_before < W_MAX - beta * HALF)
    z = delta[inside] / np.broadcast_to(beta * HALF, delta.shape)[inside]  # U(-1, 1)
    assert z.size > 20000
    assert np.abs(z).max() <= 1.0
    assert abs(z.mean()) < 0.015  # zero mean: no drift (std of the mean ~0.004)
    assert abs(z.var() - 1.0 / 3.0) < 0.01
    # clipped everywhere, including where k2 starts next to a bound
    assert np.all(gen.knots_world[:, 2, :] >= W_MIN) and np.all(gen.knots_world[:, 2, :] <= W_MAX)


# ---------------------------------------------------------------------------- determinism


def _run(gen: WrenchSequenceGenerator, steps: int, rot: np.ndarray, seed: int) -> np.ndarray:
    """Steps ``gen`` with a fixed schedule of partial resets; (steps, N, 6 * (H + 2))."""
    n = gen.num_envs
    acc_rng = np.random.default_rng(seed)  # inputs, not part of the generator's stream
    out = []
    for t in range(steps):
        lin = acc_rng.normal(0.0, 3.0, (n, 3))
        ang = acc_rng.normal(0.0, 6.0, (n, 3))
        out.append(
            np.concatenate(
                [
                    gen.observed_world,
                    gen.predictions_base(rot).reshape(n, -1),
                    gen.unobserved_base(lin, ang),
                ],
                axis=1,
            )
        )
        gen.step()
        if t % 37 == 36:
            gen.reset(np.flatnonzero((np.arange(n) + t) % 3 == 0))
        if t == 300:
            gen.reset(np.arange(n) == 1)  # boolean mask form
    return np.array(out)


def test_same_seed_is_bit_identical_and_different_seed_differs() -> None:
    cfg = WrenchGeneratorConfig()
    rot = _rotations(np.random.default_rng(9), 8)
    a = _run(WrenchSequenceGenerator(cfg, 8, np.random.default_rng(42)), 500, rot, 1)
    b = _run(WrenchSequenceGenerator(cfg, 8, np.random.default_rng(42)), 500, rot, 1)
    c = _run(WrenchSequenceGenerator(cfg, 8, np.random.default_rng(43)), 500, rot, 1)
    assert a.shape == (500, 8, 6 * 7)
    assert np.array_equal(a, b)
    assert not np.any(a == c)  # continuous draws: no value in common


def test_global_rng_is_neither_read_nor_advanced() -> None:
    before = np.random.get_state()  # noqa: NPY002 -- the legacy global state under test
    rot = _rotations(np.random.default_rng(0), 3)
    _run(WrenchSequenceGenerator(WrenchGeneratorConfig(), 3, np.random.default_rng(5)), 50, rot, 0)
    after = np.random.get_state()  # noqa: NPY002
    assert before[0] == after[0] and np.array_equal(before[1], after[1])  # type: ignore[index]
    assert before[2:] == after[2:]  # type: ignore[index]


def test_observed_stream_does_not_depend_on_unobserved_queries() -> None:
    cfg = WrenchGeneratorConfig()
    a = WrenchSequenceGenerator(cfg, 4, np.random.default_rng(6))
    b = WrenchSequenceGenerator(cfg, 4, np.random.default_rng(6))
    for _ in range(20):
        b.unobserved_base(np.ones((4, 3)), np.ones((4, 3)))  # draws noise from its own stream
        a.step()
        b.step()
    assert np.array_equal(a.observed_world, b.observed_world)


def test_state_dict_round_trip_resumes_bit_identically() -> None:
    cfg = WrenchGeneratorConfig()
    rot = _rotations(np.random.default_rng(10), 6)
    gen = WrenchSequenceGenerator(cfg, 6, np.random.default_rng(7))
    _run(gen, 120, rot, 2)
    state = pickle.loads(pickle.dumps(gen.state_dict()))
    expected = _run(gen, 300, rot, 3)

    resumed = WrenchSequenceGenerator(cfg, 6, np.random.default_rng(12345))
    resumed.load_state_dict(state)
    assert np.array_equal(_run(resumed, 300, rot, 3), expected)
    # the saved dict is a copy: running on did not change it
    again = WrenchSequenceGenerator(cfg, 6, np.random.default_rng(0))
    again.load_state_dict(state)
    assert np.array_equal(_run(again, 300, rot, 3), expected)

    with pytest.raises(ValueError, match=r"state dict is for 6 envs, this generator has 5"):
        WrenchSequenceGenerator(cfg, 5, np.random.default_rng(0)).load_state_dict(state)
    other = WrenchSequenceGenerator(_cfg(beta_range=(0.0, 0.3)), 6, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"different config \(fields \['beta_range'\]\)"):
        other.load_state_dict(state)
    other.load_state_dict(state, strict=False)
    assert np.array_equal(other.knots_world, state["knots_world"])
    with pytest.raises(ValueError, match=r"state dict lacks keys \['beta'\]"):
        gen.load_state_dict({k: v for k, v in state.items() if k != "beta"})


# ---------------------------------------------------------------------------- continuity


def test_knot_model_is_the_generator() -> None:
    """With beta = 0 the generator's knots follow x_{n+1} = A x_n exactly (up to rounding)."""
    gen = WrenchSequenceGenerator(_cfg(beta_range=(0.0, 0.0)), 16, np.random.default_rng(8))
    model = _KnotModel(DT, 200)
    x0 = gen.knots_world  # (N, 3, 6)
    for _ in range(200):
        gen.step()
    x200 = np.einsum("ij,njd->nid", np.linalg.matrix_power(model.A, 200), x0)
    np.testing.assert_allclose(gen.knots_world, x200, rtol=0, atol=1e-10 * RANGE.max())
    # spectrum: constants kept (eigenvalue 1), a stable pair at -0.756 +- 0.666i 1/s
    eig = np.linalg.eigvals(model.A)
    rates = np.sort_complex(np.log(eig.astype(complex)) / DT)
    np.testing.assert_allclose(rates, [-0.7563 - 0.6657j, -0.7563 + 0.6657j, 0.0], atol=1e-3)


def test_observed_wrench_is_continuous_with_jumps_only_at_reset() -> None:
    """|q_{n+1}(0) - q_n(0)| <= h * step_change_bound(n, beta) for every env and step.

    Numbers (dt = 0.02, in units of h): 0.079 right after a reset (knots anywhere in range,
    i.e. a slope up to 4 h/s), decaying to 0.032 for beta = 0.15 (0.016 of the range per
    step: 2.9 N / 20 ms for Fz) and to 0 for beta = 0 (the quadratic settles).
    """
    n_envs, steps = 64, 500
    model = _KnotModel(DT, steps)
    b = model.step_change_bound
    np.testing.assert_allclose(b(0, np.array([0.0, 0.15])), [0.0792, 0.0792], atol=1e-4)
    np.testing.assert_allclose(
        b(400, np.array([0.0, 0.15, 1.0])), [2.8e-4, 0.0323, 0.0395], atol=1e-4
    )

    gen = WrenchSequenceGenerator(WrenchGeneratorConfig(), n_envs, np.random.default_rng(11))
    worst_ratio, reset_jumps, late = 0.0, [], []
    for t in range(steps):
        before, n_before, beta = gen.observed_world, gen.steps_since_reset, gen.beta
        gen.step()
        reset_ids = np.arange(0, n_envs, 2) if t == 250 else np.array([], dtype=int)
        gen.reset(reset_ids)
        delta = np.abs(gen.observed_world - before) / HALF  # (N, 6)
        cont = np.setdiff1d(np.arange(n_envs), reset_ids)
        for n in np.unique(n_before[cont]):
            ids = cont[n_before[cont] == n]
            bound = b(int(n), beta[ids])[:, None]
            assert np.all(delta[ids] <= bound + 1e-9), (t, n)
            worst_ratio = max(worst_ratio, float((delta[ids] / bound).max()))
            if n >= 100:
                late.append(delta[ids])
        reset_jumps.extend(delta[reset_ids].ravel())
    # the bound is within a factor ~2 of what happens
    assert worst_ratio > 0.5
    assert np.concatenate(late).max() < 0.0323  # beta <= 0.15 after the transient
    # a reset jumps: median |U1 - U2| of two uniform knots ~ range / 3 ~ 0.6 h
    assert np.median(reset_jumps) > 0.3


# ---------------------------------------------------------------------------- predictions


def test_prediction_at_horizon_zero_is_the_applied_wrench_exactly() -> None:
    gen = WrenchSequenceGenerator(WrenchGeneratorConfig(), 32, np.random.default_rng(12))
    rot = _rotations(np.random.default_rng(13), 32)
    for t in range(200):
        pred = gen.predictions_world()
        assert pred.shape == (32, 5, 6)
        assert np.array_equal(pred[:, 0], gen.observed_world)
        assert np.array_equal(
            gen.predictions_base(rot)[:, 0], wrench_world_to_base(rot, gen.observed_world)
        )
        gen.step()
        if t % 50 == 49:
            gen.reset(np.arange(t % 7, 32, 5))


def _prediction_errors(gen: WrenchSequenceGenerator, steps: int) -> tuple[np.ndarray, ...]:
    """Run; return (pred_n(h) - applied_{n+h/dt}) / range (T', N, H, 6) and the knots."""
    m = [round(h / DT) for h in HORIZONS]
    obs, pred, knots = [], [], []
    for _ in range(steps):
        obs.append(gen.observed_world)
        pred.append(gen.predictions_world())
        knots.append(gen.knots_world)
        gen.step()
    obs_a, pred_a = np.array(obs), np.array(pred)  # (T, N, 6), (T, N, H, 6)
    valid = steps - max(m)
    err = np.stack([pred_a[:valid, :, k] - obs_a[mk : mk + valid] for k, mk in enumerate(m)], 2)
    return err / RANGE, np.array(knots)[:valid]


def test_prediction_error_with_beta_zero_is_only_the_refit() -> None:
    """beta = 0: the error of q_n(m dt) vs the wrench applied m steps later is exactly
    c_m . x_n with c_m = l(m dt) - e0 A^m (the held last knot pulls the curve towards
    itself each step), so |err| <= |c_m|_1 * (max - min of the knots) / 2.

    Exact equality for h > 0 is impossible by construction: eq. 5 re-samples (here: holds)
    the last knot instead of continuing the quadratic. If the last knot followed the
    quadratic, sliding would reproduce it exactly (checked below: c_m would vanish).
    """
    model = _KnotModel(DT, 50)
    norms = [np.abs(model.refit_coeff(round(h / DT))).sum() for h in HORIZONS]
    # worst case (knots spread over the full range, i.e. right after a reset), x range/2:
    np.testing.assert_allclose(norms, [0.0, 0.0308, 0.1056, 0.1881, 0.2456], atol=2e-4)
    slide = model.A.copy()
    slide[2] = _basis(2.0 + DT)
    for mk in (10, 40):
        np.testing.assert_allclose(
            np.linalg.matrix_power(slide, mk)[0], _basis(mk * DT), atol=1e-12
        )

    gen = WrenchSequenceGenerator(_cfg(beta_range=(0.0, 0.0)), 64, np.random.default_rng(14))
    err, knots = _prediction_errors(gen, 400)  # (T, N, H, 6), knots (T, N, 3, 6)
    spread = (knots.max(axis=2) - knots.min(axis=2)) / RANGE  # (T, N, 6)
    for k, h in enumerate(HORIZONS):
        c = model.refit_coeff(round(h / DT))
        predicted = np.einsum("i,tnid->tnd", c, knots) / RANGE
        np.testing.assert_allclose(err[:, :, k], predicted, rtol=0, atol=1e-12)
        assert np.all(np.abs(err[:, :, k]) <= norms[k] * spread / 2 + 1e-12)
        assert np.abs(err[:, :, k]).max() <= norms[k] / 2  # worst case 12.3 % at 0.8 s
    # the knots converge (~exp(-0.76 t)), so after the reset transient the error is tiny:
    # measured max over all horizons ~0.11 in the first second, 0.0045 for t in [4, 6) s
    assert np.abs(err[:50]).max() > 0.05
    assert np.abs(err[200:]).max() < 5e-3
    assert np.abs(err[300:]).max() < 1e-3


def test_prediction_error_grows_with_horizon() -> None:
    """Paper Fig. 5b: median |error| grows with the horizon (default beta ~ U(0, 0.15))."""
    gen = WrenchSequenceGenerator(WrenchGeneratorConfig(), 256, np.random.default_rng(15))
    err, _ = _prediction_errors(gen, 1000)
    abs_err = np.abs(err[250:])  # skip the first 5 s after the reset
    median = np.median(abs_err, axis=(0, 1, 3))  # (H,), fraction of the range
    assert median[0] == 0.0
    assert np.all(np.diff(median) > 0.0), median
    # measured over 8 seeds: [0, 0.0016, 0.0037, 0.0052, 0.0058] +- 10 % of the range
    # (Fx, range 120 N: 0.19, 0.45, 0.63, 0.70 N at 0.2 ... 0.8 s)
    np.testing.assert_allclose(median[1:], [0.0016, 0.0037, 0.0052, 0.0058], rtol=0.15)
    p95 = np.percentile(abs_err, 95, axis=(0, 1, 3))
    assert np.all(np.diff(p95) > 0.0), p95
    np.testing.assert_allclose(p95[1:], [0.0074, 0.0172, 0.0243, 0.0272], rtol=0.15)
    # beta drives it: the same run with beta = 0 has a ~100x smaller median at 0.8 s
    still = WrenchSequenceGenerator(_cfg(beta_range=(0.0, 0.0)), 256, np.random.default_rng(15))
    err0, _ = _prediction_errors(still, 1000)
    assert np.median(np.abs(err0[250:, :, -1])) < 0.01 * median[-1]


def test_predictions_base_rotates_force_and_torque_separately() -> None:
    rng = np.random.default_rng(16)
    gen = WrenchSequenceGenerator(WrenchGeneratorConfig(), 5, rng)
    for _ in range(30):
        gen.step()
    rot = _rotations(rng, 5)
    base = gen.predictions_base(rot)  # (N, H, 6)
    world = gen.predictions_world()
    for i in range(5):
        for k in range(len(HORIZONS)):
            np.testing.assert_allclose(base[i, k, :3], rot[i].T @ world[i, k, :3], atol=1e-12)
            np.testing.assert_allclose(base[i, k, 3:], rot[i].T @ world[i, k, 3:], atol=1e-12)
    # the paper's frame: every horizon is rotated with the CURRENT orientation
    np.testing.assert_allclose(wrench_base_to_world(rot, base), world, atol=1e-12)
    custom = gen.predictions_base(rot, horizons=[0.1, 2.0])
    assert custom.shape == (5, 2, 6)
    np.testing.assert_allclose(
        wrench_base_to_world(rot, custom)[:, 1], gen.knots_world[:, 2], atol=1e-12
    )


# ---------------------------------------------------------------------------- long run


def test_long_run_spans_the_range_without_sticking_or_drift() -> None:
    """256 envs x 5000 steps (100 s), beta = 0.15: the failure mode of a literal eq. 5 (a one-sided
    eq. 5 drifting to a bound and sticking there) must not occur in any dimension."""
    beta = 0.15
    n_envs, steps = 256, 5000
    gen = WrenchSequenceGenerator(_cfg(beta_range=(beta, beta)), n_envs, np.random.default_rng(17))
    applied = np.empty((steps, n_envs, 6), dtype=np.float32)
    for t in range(steps):
        applied[t] = gen.observed_world
        gen.step()
    x = (applied - W_MIN.astype(np.float32)) / RANGE.astype(np.float32)  # 0..1 = w_min..w_max
    flat = x.reshape(-1, 6)
    p1, p99 = np.percentile(flat, [1, 99], axis=0)
    assert np.all(p1 < 0.10) and np.all(p99 > 0.90), (p1, p99)  # measured ~0.06 / ~0.94
    near = ((flat < 0.02) | (flat > 0.98)).mean(axis=0)
    assert np.all(near < 0.05), near  # measured ~0.2 %
    mean = flat.mean(axis=0)
    assert np.all(np.abs(mean - 0.5) < 0.05), mean
    final = x[-1]  # no drift: after 100 s the envs are still spread around the middle
    assert np.all(np.abs(final.mean(axis=0) - 0.5) < 0.1)
    assert np.all(((final < 0.02) | (final > 0.98)).mean(axis=0) < 0.1)
    # the applied q(0) is not clipped (the paper clips the sampled knot only); its
    # excursion beyond [w_min, w_max] is bounded by the knot model (~27 % of the range)
    model = _KnotModel(DT, 1500)
    level = max(model.level_bound(n, beta) for n in range(1500))  # 1.548 at n = 109
    assert 1.0 < level < 1.6
    excursion = np.maximum(-flat.min(axis=0), flat.max(axis=0) - 1.0)
    assert np.all(excursion < (level - 1.0) / 2.0), excursion  # measured up to ~0.15


# ---------------------------------------------------------------------------- unobserved


def test_unobserved_coefficients_are_uniform_in_volume() -> None:
    cfg = _quiet_cfg(force_coeff_radius=8.0, torque_coeff_radius=1.5)
    gen = WrenchSequenceGenerator(cfg, 20000, np.random.default_rng(18))
    for coeff, radius in ((gen.force_coeff, 8.0), (gen.torque_coeff, 1.5)):
        r = np.linalg.norm(coeff, axis=1)
        assert coeff.shape == (20000, 3) and r.max() <= radius
        # P(|v| < rho) = (rho / r)^3: 1/8 inside r/2 (surface sampling: 0, radial: 1/2)
        assert abs((r < radius / 2).mean() - 0.125) < 0.01
        assert abs((r < 0.9 * radius).mean() - 0.729) < 0.015
        np.testing.assert_allclose(coeff.mean(axis=0) / radius, 0.0, atol=0.015)  # isotropic
    # sample_in_ball directly, zero radius
    assert np.array_equal(sample_in_ball(np.random.default_rng(0), 0.0, 3), np.zeros((3, 3)))


def test_unobserved_force_is_minus_coeff_times_acceleration() -> None:
    rng = np.random.default_rng(19)
    gen = WrenchSequenceGenerator(_quiet_cfg(), 7, rng)
    lin, ang = rng.normal(0, 3, (7, 3)), rng.normal(0, 8, (7, 3))
    w = gen.unobserved_base(lin, ang)
    np.testing.assert_array_equal(w[:, :3], -gen.force_coeff * lin)
    np.testing.assert_array_equal(w[:, 3:], -gen.torque_coeff * ang)
    # world-frame convenience: rotate in, compute in base, rotate out
    rot = _rotations(rng, 7)
    w_world = gen.unobserved_world(rot, lin, ang)
    lin_b, ang_b = np.einsum("nji,nj->ni", rot, lin), np.einsum("nji,nj->ni", rot, ang)
    expected_base = np.concatenate([-gen.force_coeff * lin_b, -gen.torque_coeff * ang_b], 1)
    np.testing.assert_allclose(wrench_world_to_base(rot, w_world), expected_base, atol=1e-12)
    # a reset re-samples the coefficients of those envs only
    f_before = gen.force_coeff
    gen.reset([2, 5])
    changed = np.any(gen.force_coeff != f_before, axis=1)
    assert changed.tolist() == [False, False, True, False, False, True, False]


def test_unobserved_noise_has_the_configured_std() -> None:
    cfg = _cfg(force_noise_std=2.0, torque_noise_std=0.5)
    gen = WrenchSequenceGenerator(cfg, 4000, np.random.default_rng(20))
    zero = np.zeros((4000, 3))
    w = np.concatenate([gen.unobserved_base(zero, zero) for _ in range(5)])  # (20000, 6)
    np.testing.assert_allclose(w.std(axis=0), [2, 2, 2, 0.5, 0.5, 0.5], rtol=0.03)
    np.testing.assert_allclose(w.mean(axis=0), 0.0, atol=0.05)
    assert not np.array_equal(w[:4000], w[4000:8000])  # fresh noise on each call


def test_disabled_parts_output_zeros() -> None:
    rng = np.random.default_rng(21)
    rot = _rotations(rng, 3)
    off = WrenchSequenceGenerator(
        _cfg(observed_enabled=False, unobserved_enabled=False), 3, np.random.default_rng(1)
    )
    on = WrenchSequenceGenerator(WrenchGeneratorConfig(), 3, np.random.default_rng(1))
    acc = np.ones((3, 3))
    assert np.array_equal(off.observed_world, np.zeros((3, 6)))
    assert np.array_equal(off.predictions_base(rot), np.zeros((3, 5, 6)))
    assert np.array_equal(off.unobserved_base(acc, acc), np.zeros((3, 6)))
    # the flags gate outputs: the random streams advance as with both enabled, but a
    # disabled disturbance has zero coefficients (what the privileged observation reads)
    off.step()
    on.step()
    assert np.array_equal(off.knots_world, on.knots_world)
    assert np.array_equal(off.force_coeff, np.zeros((3, 3)))
    assert np.array_equal(off.torque_coeff, np.zeros((3, 3)))
    assert np.abs(on.force_coeff).max() > 0.0
    assert off._rng_unobserved.random() == on._rng_unobserved.random()


# ---------------------------------------------------------------------------- frames


def test_rotate_wrench_shapes_and_errors() -> None:
    rng = np.random.default_rng(22)
    rot = _rotations(rng, 4)
    w = rng.normal(size=(4, 5, 6))
    out = rotate_wrench(rot, w)
    assert out.shape == (4, 5, 6)
    np.testing.assert_allclose(out[2, 3, 3:], rot[2] @ w[2, 3, 3:], atol=1e-12)
    np.testing.assert_allclose(rotate_wrench(rot[0], w[0, 0]), out[0, 0], atol=1e-12)
    np.testing.assert_allclose(wrench_world_to_base(rot, out), w, atol=1e-12)
    with pytest.raises(ValueError, match=r"must have shape \(\.\.\., 6\)"):
        rotate_wrench(rot, np.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"must have shape \(\.\.\., 3, 3\)"):
        rotate_wrench(np.zeros((4, 3)), w)
    with pytest.raises(ValueError, match=r"batch shape \(4,\) must be a prefix"):
        rotate_wrench(rot, np.zeros((3, 6)))


def test_wrench_to_com_algebra() -> None:
    rng = np.random.default_rng(23)
    w, p, c = rng.normal(size=(5, 6)), rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    at_c = wrench_to_com(w, p, c)
    np.testing.assert_array_equal(at_c[:, :3], w[:, :3])
    np.testing.assert_allclose(at_c[:, 3:], w[:, 3:] + np.cross(p - c, w[:, :3]), atol=1e-14)
    np.testing.assert_allclose(wrench_to_com(at_c, c, p), w, atol=1e-12)  # and back
    np.testing.assert_array_equal(wrench_to_com(w, p, p), w)
    with pytest.raises(ValueError, match=r"point_world must have shape \(\.\.\., 3\)"):
        wrench_to_com(w, np.zeros((5, 2)), c)


_FREE_BODY_XML = """
<mujoco>
  <option gravity="0 0 0" timestep="0.002"/>
  <worldbody>
    <body name="base" pos="0.3 -0.2 0.6">
      <freejoint/>
      <inertial pos="0.07 -0.04 0.03" quat="0.9 0.1 0.3 0.2" mass="12.0"
                diaginertia="0.4 0.7 0.9"/>
      <geom type="box" size="0.3 0.15 0.1"/>
    </body>
  </worldbody>
</mujoco>
"""


def test_wrench_to_com_matches_mujoco_apply_ft() -> None:
    """A wrench at the body frame origin (the base's geometric centre) written through
    ``xfrc_applied`` via ``wrench_to_com`` gives the same ``qacc`` as ``mj_applyFT`` at
    that point."""
    model = mujoco.MjModel.from_xml_string(_FREE_BODY_XML)
    body = model.body("base").id
    rng = np.random.default_rng(24)
    for _ in range(5):
        qpos = model.qpos0.copy()
        quat = rng.normal(size=4)
        qpos[3:7] = quat / np.linalg.norm(quat)
        qvel = rng.normal(size=model.nv)
        force, torque = rng.normal(0, 50, 3), rng.normal(0, 20, 3)

        data = mujoco.MjData(model)
        data.qpos[:], data.qvel[:] = qpos, qvel
        mujoco.mj_forward(model, data)
        point = data.xpos[body].copy()  # body frame origin, world
        com = data.xipos[body].copy()
        assert np.linalg.norm(point - com) > 0.05  # the COM offset is real
        data.xfrc_applied[body] = wrench_to_com(np.concatenate([force, torque]), point, com)
        mujoco.mj_forward(model, data)
        qacc_xfrc = data.qacc.copy()

        ref = mujoco.MjData(model)
        ref.qpos[:], ref.qvel[:] = qpos, qvel
        mujoco.mj_forward(model, ref)
        qfrc = np.zeros(model.nv)
        mujoco.mj_applyFT(model, ref, force, torque, point, body, qfrc)
        ref.qfrc_applied[:] = qfrc
        mujoco.mj_forward(model, ref)
        np.testing.assert_allclose(qacc_xfrc, ref.qacc, rtol=0, atol=1e-9)

        # without the r x F shift the angular acceleration is wrong
        data.xfrc_applied[body] = np.concatenate([force, torque])
        mujoco.mj_forward(model, data)
        assert np.abs(data.qacc - ref.qacc).max() > 1e-2
