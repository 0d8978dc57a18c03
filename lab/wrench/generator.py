"""Wrench sequence generator: paper Ma et al. 2022, Sec. III-C, eq. 4-6.

The generator stands in for the arm during locomotion training. Per environment it
produces two wrenches on the base (``[Fx, Fy, Fz, Tx, Ty, Tz]``, N and Nm):

Observed wrench (eq. 4-5), world frame
--------------------------------------
Per env and per dimension a quadratic ``q(s)`` over the 2 s window after the current time
is held in Lagrange form through three knots ``k = (k0, k1, k2)`` at relative times
``s = 0, 1, 2`` s::

    q(s) = l0(s) k0 + l1(s) k1 + l2(s) k2,
    l0 = (s - 1)(s - 2) / 2,   l1 = -s (s - 2),   l2 = s (s - 1) / 2.

* Reset (eq. 4): ``k0, k1, k2 ~ U(w_min, w_max)`` and ``beta ~ U(beta_lo, beta_hi)``.
* Step (``dt`` = 0.02 s): the window slides by ``dt``. The new knots at ``s = 0`` and
  ``s = 1`` are the old quadratic at ``s = dt`` and ``s = 1 + dt``; the new knot at
  ``s = 2`` is ``clip(k2 + u, w_min, w_max)`` with ``u ~ U(-beta h, +beta h)`` and
  ``h = (w_max - w_min) / 2``.
* Applied now: ``q(0) = k0``. Observed by the policy (eq. 6): ``q`` at the horizons
  ``(0, 0.2, 0.4, 0.6, 0.8)`` s, rotated into the base frame at the current time.

The increment of the last knot is zero-mean and symmetric (eq. 5 as ``config`` reads it).

State-space view (used by the tests' analytic bounds). Per dimension the knots evolve as
``k_{n+1} = A k_n + e2 delta_n`` with ``A = [l(dt); l(1 + dt); e2]`` and ``delta_n`` the
clipped increment, ``|delta_n| <= beta h``. With no increments (beta = 0) the
quadratic does not just slide: the held ``k2`` differs from ``q(2 + dt)`` by
``~ q'(2) dt`` every step, so the re-fit pulls the curve towards ``k2``. ``A`` has the
eigenvalue 1 (constants are preserved) and a stable complex pair with
``|lambda| ~ 1 - 0.75 dt`` (continuous time: ``-0.75 +- 0.66i`` 1/s), so ``q(0)`` is a
smoothed, slightly oscillatory image of the ``k2`` random walk and the reset transient
decays with ~1.3 s. Because of that re-fit a prediction ``q(h)`` for ``h > 0`` can never
equal the wrench actually applied ``h`` later, even for beta = 0 (and for beta > 0 the new
``k2`` samples add to the error); only ``h = 0`` is exact. The applied ``q(0)`` is NOT
clipped (the paper clips only the sampled knot): a quadratic through knots in range can
leave it between them (by up to 1/8 of the range on [0, 2]) and the smoother's step
response overshoots by ~3 %: the tests bound ``q(0)`` to 27 % of the range outside it.

Unobserved disturbance, base frame
----------------------------------
At reset ``v_force`` (N, 3) and ``v_torque`` (N, 3) are drawn uniformly in volume in balls
of radius ``force_coeff_radius`` (kg) and ``torque_coeff_radius`` (kg m^2). Each call to
:meth:`WrenchSequenceGenerator.unobserved_base` returns, in the base frame,
``f = -v_force * a_base + n_f`` and ``t = -v_torque * alpha_base + n_t`` (elementwise
products; ``n ~ N(0, std^2)`` fresh on every call). The minus sign makes a positive
coefficient the inertial reaction ``-m a`` of a payload carried by the base (inverse
dynamics with base acceleration ignored misses exactly this term, paper Sec. III-C); the
coefficients are drawn from a ball centred at 0, so the sign is random anyway.

Randomness: the generator spawns two child streams from the ``np.random.Generator`` it is
given, one for the observed part (knots, beta, increments) and one for the unobserved part
(coefficients, noise), so the observed sequence does not depend on how often the
unobserved disturbance is queried. ``observed_enabled`` / ``unobserved_enabled`` gate the
outputs only (disabled parts return zeros), sampling is unchanged.

Arrays or tensors: built with ``tensor_like`` (a torch tensor), the generator keeps its
state as tensors on that tensor's device and dtype and draws from two ``torch.Generator``
seeded from the two child streams; its inputs and outputs are then tensors
(``lab.arrays``). The numbers are those of the same equations, not of the numpy streams.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lab.arrays import (
    Array,
    contiguous,
    draw_normal,
    draw_random,
    draw_uniform,
    is_tensor,
    like,
    namespace,
    to_numpy,
    torch_generator,
    zeros,
)
from lab.arrays import copy as _copy
from lab.wrench.config import (
    WINDOW_S,
    WrenchGeneratorConfig,
    lagrange_basis,
)
from lab.wrench.frames import wrench_base_to_world, wrench_world_to_base

__all__ = ["WrenchSequenceGenerator", "sample_in_ball"]


_STATE_VERSION = 1
_STATE_KEYS = ("version", "num_envs", "cfg", "knots_world", "beta", "force_coeff", "torque_coeff",
               "steps_since_reset", "rng_observed", "rng_unobserved")  # fmt: skip


def sample_in_ball(rng: Any, radius: float, num: int, ref: Array = None) -> Array:
    """``num`` points uniform in VOLUME in the 3-D ball of ``radius`` about 0: (num, 3).

    Direction: a normalised standard normal; radius ``r U^(1/3)`` so that
    ``P(|v| < rho) = (rho / r)^3`` (uniform on the surface would be ``U^0``, uniform in
    radius ``U^1``; both are wrong for "uniformly in spheres"). ``rng``: a numpy
    ``Generator``, or a ``torch.Generator`` with a tensor ``ref`` (device and dtype).
    """
    ref = np.zeros(()) if ref is None else ref
    xp = namespace(ref)
    direction = draw_normal(rng, (num, 3), ref)
    norm = xp.linalg.norm(direction, axis=1, keepdims=True)
    # A zero normal vector has probability 0; guard the division anyway.
    safe = direction / xp.where(norm > 0.0, norm, 1.0)
    direction = xp.where(norm > 0.0, safe, like(ref, [1.0, 0.0, 0.0]))
    r = radius * (draw_random(rng, (num,), ref) ** (1.0 / 3.0) if is_tensor(ref)
                  else np.cbrt(draw_random(rng, (num,), ref)))  # fmt: skip
    return direction * r[:, None]


class WrenchSequenceGenerator:
    """Vectorised wrench sequence generator for ``num_envs`` environments (eq. 4-6).

    Typical loop (policy at ``cfg.dt``)::

        gen = WrenchSequenceGenerator(cfg, num_envs, np.random.default_rng(seed))
        wrench_world = gen.observed_world                       # (N, 6), apply now
        obs_seq_base = gen.predictions_base(R_world_base)       # (N, H, 6), to the policy
        dist_base = gen.unobserved_base(lin_acc_base, ang_acc_base)  # (N, 6)
        gen.step()                                              # advance by dt
        gen.reset(done_env_ids)                                 # new episode for some envs

    ``cfg`` is a validated configuration and ``num_envs`` is N >= 1. ``rng`` is an explicit
    seeded generator; two child streams are spawned from it (see module docstring). A
    ``tensor_like`` tensor puts the state on its device (module docstring). All envs are
    reset on construction.
    """

    def __init__(
        self,
        cfg: WrenchGeneratorConfig,
        num_envs: int,
        rng: np.random.Generator,
        tensor_like: Array = None,
    ) -> None:
        if not isinstance(cfg, WrenchGeneratorConfig):
            raise ValueError(f"cfg must be a WrenchGeneratorConfig; got {type(cfg).__name__}")
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1; got {num_envs!r}")
        if not isinstance(rng, np.random.Generator):
            raise ValueError(
                "rng must be a seeded np.random.Generator (e.g. np.random.default_rng(seed)); "
                f"got {type(rng).__name__}"
            )
        self._cfg = cfg
        self._num_envs = int(num_envs)
        # numpy Generators, or torch.Generators for a tensor state
        self._rng_observed: Any = None
        self._rng_unobserved: Any = None
        self._rng_observed, self._rng_unobserved = rng.spawn(2)
        ref = np.zeros(()) if tensor_like is None else tensor_like
        self._ref = ref  # the kind, dtype and device of every array
        if is_tensor(ref):
            self._rng_observed = torch_generator(self._rng_observed, ref)
            self._rng_unobserved = torch_generator(self._rng_unobserved, ref)

        self._w_min = like(ref, cfg.w_min)  # (6,)
        self._w_max = like(ref, cfg.w_max)  # (6,)
        self._half_range = like(ref, cfg.half_range)  # (6,)
        self._horizons = like(ref, cfg.horizons)  # (H,)
        # Rows: the old quadratic at s = dt and s = 1 + dt -> the new knots k0, k1.
        self._basis_step = like(ref, lagrange_basis([cfg.dt, 1.0 + cfg.dt]))  # (2, 3)
        self._basis_horizons = like(ref, lagrange_basis(cfg.horizons))  # (H, 3)

        n = self._num_envs
        # Knot-major layout (3, N, 6) so that sliding and evaluating the quadratic are one
        # (K, 3) @ (3, N * 6) matrix product each (7x faster than a batched (N, 3, 6) one).
        self._knots_world = zeros(ref, (3, n, 6))  # (knot, N, dim)
        self._beta = zeros(ref, (n,))  # (N,)
        self._force_coeff = zeros(ref, (n, 3))  # (N, 3) kg
        self._torque_coeff = zeros(ref, (n, 3))  # (N, 3) kg m^2
        self._steps_since_reset = namespace(ref).zeros_like(self._beta, dtype=namespace(ref).int64)
        self.reset()

    # ------------------------------------------------------------------ properties
    @property
    def cfg(self) -> WrenchGeneratorConfig:
        return self._cfg

    @property
    def num_envs(self) -> int:
        return self._num_envs

    @property
    def horizons(self) -> Array:
        """(H,) prediction horizons (s) of :meth:`predictions_world` by default."""
        return _copy(self._horizons)

    @property
    def beta(self) -> Array:
        """(N,) per-episode beta of eq. 5 (privileged observation)."""
        return _copy(self._beta)

    @property
    def force_coeff(self) -> Array:
        """(N, 3) ``v_force`` (kg), base frame (privileged observation)."""
        return _copy(self._force_coeff)

    @property
    def torque_coeff(self) -> Array:
        """(N, 3) ``v_torque`` (kg m^2), base frame (privileged observation)."""
        return _copy(self._torque_coeff)

    @property
    def knots_world(self) -> Array:
        """(N, 3, 6) knots of the quadratic at s = 0, 1, 2 s, world frame."""
        return contiguous(self._knots_world.swapaxes(0, 1))

    @property
    def steps_since_reset(self) -> Array:
        """(N,) number of :meth:`step` calls since each env's last reset."""
        return _copy(self._steps_since_reset)

    @property
    def observed_world(self) -> Array:
        """(N, 6) observed wrench applied now, ``q(0) = k0``, world frame, N / Nm."""
        if not self._cfg.observed_enabled:
            return zeros(self._ref, (self._num_envs, 6))
        return _copy(self._knots_world[0])

    # ------------------------------------------------------------------ dynamics
    def _env_ids(self, env_ids: Any) -> Any:
        if env_ids is None:
            return None
        if is_tensor(env_ids) and is_tensor(self._ref):  # the env's own indices, on its
            return env_ids  # device: not checked on the host (a copy at every reset)
        ids = to_numpy(env_ids) if is_tensor(env_ids) else np.asarray(env_ids)
        if ids.dtype == np.bool_:
            if ids.shape != (self._num_envs,):
                raise ValueError(
                    f"a boolean env_ids mask must have shape ({self._num_envs},); got {ids.shape}"
                )
            return np.flatnonzero(ids)
        if ids.ndim != 1 or not (ids.size == 0 or np.issubdtype(ids.dtype, np.integer)):
            raise ValueError(
                "env_ids must be None, a 1-D integer array of env indices or a boolean mask "
                f"of shape ({self._num_envs},); got dtype {ids.dtype}, shape {ids.shape}"
            )
        ids = ids.astype(np.intp)
        if ids.size and (ids.min() < 0 or ids.max() >= self._num_envs):
            raise ValueError(
                f"env_ids must lie in [0, {self._num_envs - 1}]; got min {ids.min()}, "
                f"max {ids.max()}"
            )
        if np.unique(ids).size != ids.size:
            raise ValueError("env_ids must not contain duplicates")
        return ids

    def reset(self, env_ids: ArrayLike | None = None) -> None:
        """Start a new episode for ``env_ids`` (all envs if None), eq. 4.

        Re-samples the knots ``~ U(w_min, w_max)``, beta ``~ U(beta_range)`` and the
        unobserved coefficient vectors; other envs are untouched. ``env_ids`` is a ``(K,)``
        array of integer indices or an ``(N,)`` boolean mask.
        """
        ids = self._env_ids(env_ids)
        sel: slice | NDArray[np.intp] = slice(None) if ids is None else ids
        k = self._num_envs if ids is None else int(ids.shape[0])
        if k == 0:
            return
        cfg, ref = self._cfg, self._ref
        rng = self._rng_observed
        self._knots_world[:, sel] = draw_uniform(rng, self._w_min, self._w_max, (3, k, 6), ref)
        self._beta[sel] = draw_uniform(rng, cfg.beta_range[0], cfg.beta_range[1], (k,), ref)
        rng = self._rng_unobserved
        self._force_coeff[sel] = sample_in_ball(rng, cfg.force_coeff_radius, k, ref)
        self._torque_coeff[sel] = sample_in_ball(rng, cfg.torque_coeff_radius, k, ref)
        if not cfg.unobserved_enabled:  # drawn anyway (same random stream), but not in force:
            self._force_coeff[sel] = 0.0  # the privileged observation must read what acts
            self._torque_coeff[sel] = 0.0
        self._steps_since_reset[sel] = 0

    def step(self) -> None:
        """Slide every env's window by ``dt`` (eq. 5, zero-mean reading).

        ``k0, k1 <- q(dt), q(1 + dt)``; ``k2 <- clip(k2 + U(-beta h, beta h), w_min, w_max)``.
        """
        knots = self._knots_world  # (3, N, 6)
        n = self._num_envs
        k01 = self._basis_step @ knots.reshape(3, n * 6)  # (2, 3) @ (3, N * 6)
        u = draw_uniform(self._rng_observed, -1.0, 1.0, (n, 6), self._ref)
        k2 = knots[2] + (self._beta[:, None] * self._half_range) * u
        knots[0:2] = k01.reshape(2, n, 6)
        knots[2] = namespace(k2).clip(k2, self._w_min, self._w_max)
        self._steps_since_reset += 1

    # ------------------------------------------------------------------ observations
    def _basis_for(self, horizons: ArrayLike | None) -> Array:
        if horizons is None:
            return self._basis_horizons
        h = to_numpy(horizons) if is_tensor(horizons) else np.asarray(horizons, np.float64)
        if h.ndim != 1 or h.size == 0 or not np.all((h >= 0.0) & (h <= WINDOW_S)):
            raise ValueError(
                f"horizons must be a non-empty 1-D array of times in [0, {WINDOW_S:g}] s; "
                f"got {np.asarray(horizons).tolist()!r}"
            )
        return like(self._ref, lagrange_basis(h))

    def predictions_world(self, horizons: ArrayLike | None = None) -> Array:
        """Predicted observed wrench ``q(h)`` at the horizons, world frame (eq. 6).

        ``horizons`` ``(H,)`` are relative times (s) in [0, 2]; None uses ``cfg.horizons``.
        Returns ``wrench_world_seq``, ``(N, H, 6)``; horizon 0 equals :attr:`observed_world`.
        """
        basis = self._basis_for(horizons)  # (H, 3)
        if not self._cfg.observed_enabled:
            return zeros(self._ref, (self._num_envs, basis.shape[0], 6))
        n = self._num_envs
        seq = basis @ self._knots_world.reshape(3, n * 6)  # (H, 3) @ (3, N * 6)
        return contiguous(seq.reshape(-1, n, 6).swapaxes(0, 1))  # (N, H, 6)

    def predictions_base(self, R_world_base: ArrayLike, horizons: ArrayLike | None = None) -> Array:
        """Predicted observed wrench in the base frame at the CURRENT time (eq. 6).

        Every horizon is rotated with today's orientation (the paper: "expressed in the
        body frame at time 0"): ``f_base = R^T f_world``, ``t_base = R^T t_world``.
        ``R_world_base`` ``(N, 3, 3)`` is the base orientation (columns are base axes in
        world); ``horizons`` ``(H,)`` are relative times (s) in [0, 2], None for
        ``cfg.horizons``. Returns ``wrench_base_seq``, ``(N, H, 6)``.
        """
        R = self._check(R_world_base, (self._num_envs, 3, 3), "R_world_base")
        return wrench_world_to_base(R, self.predictions_world(horizons))

    def unobserved_base(self, lin_acc_base: ArrayLike, ang_acc_base: ArrayLike) -> Array:
        """Unobserved disturbance in the base frame (Sec. III-C, "Unobserved disturbances").

        ``f = -v_force * a_base + N(0, force_noise_std^2)``,
        ``t = -v_torque * alpha_base + N(0, torque_noise_std^2)`` (elementwise). Draws
        fresh noise on every call (call once per simulation step).

        ``lin_acc_base`` ``(N, 3)`` (m/s^2) and ``ang_acc_base`` ``(N, 3)`` (rad/s^2) are the
        base's linear and angular accelerations in the base frame. Returns ``wrench_base``,
        ``(N, 6)`` in N / Nm, acting at the same point as the observed wrench.
        """
        a = self._check(lin_acc_base, (self._num_envs, 3), "lin_acc_base")
        alpha = self._check(ang_acc_base, (self._num_envs, 3), "ang_acc_base")
        out = zeros(self._ref, (self._num_envs, 6))
        if not self._cfg.unobserved_enabled:
            return out
        noise = draw_normal(self._rng_unobserved, (self._num_envs, 6), self._ref)
        out[:, 0:3] = -self._force_coeff * a + self._cfg.force_noise_std * noise[:, 0:3]
        out[:, 3:6] = -self._torque_coeff * alpha + self._cfg.torque_noise_std * noise[:, 3:6]
        return out

    def unobserved_world(
        self, R_world_base: ArrayLike, lin_acc_world: ArrayLike, ang_acc_world: ArrayLike
    ) -> Array:
        """:meth:`unobserved_base` with world-frame accelerations in and wrench out.

        ``a_base = R^T a_world``, ``alpha_base = R^T alpha_world``; the base-frame wrench is
        rotated back with ``R``. ``R_world_base`` ``(N, 3, 3)`` is the base orientation;
        ``lin_acc_world`` ``(N, 3)`` (m/s^2) and ``ang_acc_world`` ``(N, 3)`` (rad/s^2) are
        the base's linear and angular accelerations in the world frame. Returns
        ``wrench_world``, ``(N, 6)``.
        """
        R = self._check(R_world_base, (self._num_envs, 3, 3), "R_world_base")
        a = self._check(lin_acc_world, (self._num_envs, 3), "lin_acc_world")
        alpha = self._check(ang_acc_world, (self._num_envs, 3), "ang_acc_world")
        xp = namespace(R)
        a_base = xp.einsum("nji,nj->ni", R, a)
        alpha_base = xp.einsum("nji,nj->ni", R, alpha)
        return wrench_base_to_world(R, self.unobserved_base(a_base, alpha_base))

    @staticmethod
    def _check(value: Any, shape: tuple[int, ...], name: str) -> Array:
        arr = value if is_tensor(value) else np.asarray(value, dtype=np.float64)
        if arr.shape != shape:
            raise ValueError(f"{name} must have shape {shape}; got {arr.shape}")
        return arr

    # ------------------------------------------------------------------ checkpointing
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume bit-identically (copies; safe to pickle/np.savez).

        Keys: ``version``, ``num_envs``, ``cfg`` (dict of the config fields),
        ``knots_world`` (N, 3, 6), ``beta`` (N,), ``force_coeff`` (N, 3),
        ``torque_coeff`` (N, 3), ``steps_since_reset`` (N,), ``rng_observed`` and
        ``rng_unobserved`` (bit-generator states).
        """
        return {
            "version": _STATE_VERSION,
            "num_envs": self._num_envs,
            "cfg": dataclasses.asdict(self._cfg),
            "knots_world": to_numpy(self.knots_world),
            "beta": to_numpy(self._beta),
            "force_coeff": to_numpy(self._force_coeff),
            "torque_coeff": to_numpy(self._torque_coeff),
            "steps_since_reset": to_numpy(self._steps_since_reset),
            "rng_observed": self._rng_state(self._rng_observed),
            "rng_unobserved": self._rng_state(self._rng_unobserved),
        }

    def _rng_state(self, rng: Any) -> Any:
        if is_tensor(self._ref):  # a torch.Generator's state, as numpy bytes
            return {"torch_generator": to_numpy(rng.get_state())}
        return copy.deepcopy(rng.bit_generator.state)

    def load_state_dict(self, state: dict[str, Any], strict: bool = True) -> None:
        """Restore a :meth:`state_dict`; the next outputs match the saved run exactly.

        ``state`` is a dict from :meth:`state_dict` of a generator with the same
        ``num_envs``. With ``strict`` (the default, True) the saved config must equal this
        generator's config; False allows e.g. a changed beta range or noise (curriculum),
        which is then no longer an exact resume.
        """
        missing = [key for key in _STATE_KEYS if key not in state]
        if missing:
            raise ValueError(f"state dict lacks keys {missing}; pass a dict from state_dict()")
        if state["version"] != _STATE_VERSION:
            raise ValueError(
                f"state dict version {state['version']!r} is not supported "
                f"(this code reads version {_STATE_VERSION})"
            )
        if int(state["num_envs"]) != self._num_envs:
            raise ValueError(
                f"state dict is for {state['num_envs']} envs, this generator has {self._num_envs}"
            )
        if strict:
            try:  # normalise (e.g. lists from a JSON round trip) before comparing
                saved_cfg = dataclasses.asdict(WrenchGeneratorConfig(**state["cfg"]))
            except (TypeError, ValueError) as exc:
                raise ValueError(f"state dict holds an unusable config: {exc}") from exc
            mine = dataclasses.asdict(self._cfg)
            diff = sorted(k for k in mine if saved_cfg[k] != mine[k])
            if diff:
                raise ValueError(
                    f"state dict was saved with a different config (fields {diff}); build the "
                    "generator with the saved config or pass strict=False"
                )
        n = self._num_envs
        arrays = {
            "knots_world": (n, 3, 6),
            "beta": (n,),
            "force_coeff": (n, 3),
            "torque_coeff": (n, 3),
            "steps_since_reset": (n,),
        }
        loaded: dict[str, NDArray[Any]] = {}
        for key, shape in arrays.items():
            arr = np.asarray(state[key])
            if arr.shape != shape:
                raise ValueError(f"state dict {key!r} must have shape {shape}; got {arr.shape}")
            loaded[key] = arr
        self._load_rng_states(state["rng_observed"], state["rng_unobserved"])
        ref = self._ref
        self._knots_world[...] = like(ref, loaded["knots_world"].transpose(1, 0, 2))
        self._beta[...] = like(ref, loaded["beta"])
        self._force_coeff[...] = like(ref, loaded["force_coeff"])
        self._torque_coeff[...] = like(ref, loaded["torque_coeff"])
        self._steps_since_reset[...] = like(self._steps_since_reset, loaded["steps_since_reset"])

    def _load_rng_states(self, observed: Any, unobserved: Any) -> None:
        """Both streams' saved states, or neither (``ValueError`` on an unusable one)."""
        gens = (self._rng_observed, self._rng_unobserved)
        if is_tensor(self._ref):
            import torch

            saved = [g.get_state() for g in gens]
            try:
                for g, st in zip(gens, (observed, unobserved), strict=True):
                    g.set_state(torch.from_numpy(np.asarray(st["torch_generator"], np.uint8)))
            except (TypeError, ValueError, KeyError, RuntimeError) as exc:
                for g, st in zip(gens, saved, strict=True):
                    g.set_state(st)
                raise ValueError(
                    f"state dict holds an unusable random-generator state: {exc}"
                ) from exc
            return
        rng_obs, rng_unobs = (g.bit_generator for g in gens)
        saved_obs, saved_unobs = rng_obs.state, rng_unobs.state
        try:
            rng_obs.state = copy.deepcopy(observed)
            rng_unobs.state = copy.deepcopy(unobserved)
        except (TypeError, ValueError, KeyError) as exc:
            rng_obs.state, rng_unobs.state = saved_obs, saved_unobs
            raise ValueError(f"state dict holds an unusable random-generator state: {exc}") from exc
