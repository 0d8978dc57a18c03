"""The MPC's parameters and its result: the fitted base model, cost weights, horizon,
bounds and solver options (``MpcConfig``), and one tick's plan (``MpcResult``).

State layout (``n`` arm joints): ``x = [p (NB = 6), v (I_V..I_V+3), c (I_C..I_C+3),
theta (n), omega (n)]``, ``NXB = 12`` base states; inputs ``u = [c' (NB_U = 3), alpha (n)
(, s)]``.
"""

from __future__ import annotations

import enum
import json
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from lab.paths import BASE_MODEL_PATH
from lab.robot import constants as C

NB = 6  # base pose block [p_x, p_y, p_z, r_x, r_y, r_z]
I_V = 6  # base velocity block [v_x, v_y, w_z] (heading frame), states I_V..I_V+3
I_C = 9  # base command block [c_x, c_y, c_wz] (heading frame), states I_C..I_C+3
NXB = 12  # base states: pose, velocity, command; the joints follow
NB_U = 3  # base command-rate inputs [c_x', c_y', c_wz']
N_BASE_PARAMS = 6  # ``BaseModelParams.as_array``
N_REST = 6  # per node: the rest pose (p_z, roll, pitch) and the sway to come (dx, dy, dyaw)
N_ANCHOR_PARAMS = 6  # the anchor [x, y, yaw], its weights [w_xy, w_yaw], the arm's alpha


@dataclass(frozen=True)
class ParamLayout:
    """Where each block sits in the MPC's parameter vector ``p`` (``n`` arm joints, ``nx``
    states, ``K`` intervals), in order:

    - ``x0`` (nx,): the measured state;
    - ``target`` (3 (K+1),): the end-effector target at each node, node-major;
    - ``q_nom`` (n,): the nominal posture;
    - ``base`` (N_BASE_PARAMS,): the base model (``BaseModelParams.as_array``);
    - ``rest`` (N_REST (K+1),): per node, node-major, the pose the base relaxes to (p_z,
      roll, pitch) and the gait's sway still to come there (dx, dy, dyaw; ``base_motion``);
    - ``anchor`` (3,): the station-keeping anchor [x, y, yaw] (world);
    - ``anchor_w`` (2,): its weights [w_xy, w_yaw] (zero: no anchor);
    - ``alpha``: the arm's acceleration weight on a base that may walk (alpha_walking, or
      alpha_station with an anchor);
    - ``track`` (2,): the running end-effector and joint-speed weights on a base that may
      walk ``[ee, omega]``, or ``[ee_station, omega_station]`` with an anchor;
    - ``load``: the known load in the hand (kg; ``lab.robot.hand_load``), in the torque
      bound's inverse dynamics.

    The OCP reads ``p`` through these slices and ``ArmMpc`` fills it through them."""

    nx: int
    n: int
    K: int

    def _at(self, start: int, size: int) -> slice:
        return slice(start, start + size)

    @property
    def x0(self) -> slice:
        return slice(0, self.nx)

    @property
    def target(self) -> slice:
        return self._at(self.nx, 3 * (self.K + 1))

    @property
    def q_nom(self) -> slice:
        return self._at(self.target.stop, self.n)

    @property
    def base(self) -> slice:
        return self._at(self.q_nom.stop, N_BASE_PARAMS)

    @property
    def rest(self) -> slice:
        return self._at(self.base.stop, N_REST * (self.K + 1))

    @property
    def anchor(self) -> slice:
        return self._at(self.rest.stop, 3)

    @property
    def anchor_w(self) -> slice:
        return self._at(self.anchor.stop, 2)

    @property
    def alpha(self) -> int:
        return self.anchor_w.stop

    @property
    def track(self) -> slice:
        return self._at(self.alpha + 1, 2)

    @property
    def load(self) -> int:
        return self.track.stop

    @property
    def size(self) -> int:
        return self.load + 1


SOLVERS = ("rti", "ipopt")
BASE_RESTS = ("measured", "nominal")
_DOC_KEYS = ("source", "date", "notes")  # documentation entries of base_model.json


@dataclass(frozen=True)
class BaseModelParams:
    """First-order base model of paper eq. 3, fitted from the locomotion policy's step
    responses and stored in ``policies/base_model.json``.

    ``kappa_1`` (1/s): decay rate of the base height ``p_z`` towards ``h_des`` (m);
    ``kappa_2``, ``kappa_3`` (1/s): decay rates of roll and pitch towards zero;
    ``kappa_v``, ``kappa_w`` (1/s): rates at which the base's horizontal velocity and yaw
    rate follow the command, ``v' = kappa_v (c_xy - v)``, ``w_z' = kappa_w (c_wz - w_z)``.
    """

    kappa_1: float = 5.0
    kappa_2: float = 5.0
    kappa_3: float = 5.0
    h_des: float = 0.5
    kappa_v: float = 4.0
    kappa_w: float = 4.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"BaseModelParams.{f.name} must be a finite number, got {v!r}")
        for name in ("kappa_1", "kappa_2", "kappa_3", "kappa_v", "kappa_w"):
            if not 0.0 < getattr(self, name) <= 1000.0:
                raise ValueError(
                    f"BaseModelParams.{name} must be in (0, 1000] 1/s, got {getattr(self, name)}"
                )
        if not 0.1 <= self.h_des <= 1.5:
            raise ValueError(f"BaseModelParams.h_des must be in [0.1, 1.5] m, got {self.h_des}")

    def as_array(self) -> np.ndarray:
        """(6,) = [kappa_1, kappa_2, kappa_3, h_des, kappa_v, kappa_w]."""
        return np.array(
            [self.kappa_1, self.kappa_2, self.kappa_3, self.h_des, self.kappa_v, self.kappa_w]
        )

    @staticmethod
    def from_dict(d: dict[str, Any]) -> BaseModelParams:
        """Read ``{"kappa": [k1, k2, k3], "h_des": h, "kappa_v": kv, "kappa_w": kw}`` (what
        ``lab.eval.fit_base_model`` writes) or ``kappa_1``, ``kappa_2``, ``kappa_3``
        separately; missing keys keep their defaults. ``source``, ``date``,
        ``notes`` and keys starting with ``_`` are documentation. Raises ValueError for
        anything else, listing the allowed keys."""
        allowed = ["h_des", "kappa", "kappa_1", "kappa_2", "kappa_3", "kappa_v", "kappa_w"]
        values: dict[str, float] = {}

        def number(key: str, v: Any) -> float:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"base-model key {key!r} must be a number, got {v!r}")
            return float(v)

        for k, v in d.items():
            if k.startswith("_") or k in _DOC_KEYS:
                continue
            if k == "kappa":
                if not isinstance(v, list) or len(v) != 3:
                    raise ValueError(
                        f"'kappa' must be a list [kappa_1, kappa_2, kappa_3], got {v!r}"
                    )
                for i, vi in enumerate(v):
                    values[f"kappa_{i + 1}"] = number(f"kappa[{i}]", vi)
            elif k in allowed:
                values[k] = number(k, v)
            else:
                raise ValueError(f"unknown base-model key {k!r}; allowed: {allowed}")
        return BaseModelParams(**values)

    @staticmethod
    def load(path: str | Path | None = None, strict: bool = False) -> BaseModelParams:
        """Parameters from ``path`` (default ``policies/base_model.json``); the defaults when
        the file does not exist. A malformed file raises ValueError when ``strict``, else
        warns and falls back to the defaults (a bad file never stops the app)."""
        p = Path(path) if path is not None else BASE_MODEL_PATH
        if not p.exists():
            return BaseModelParams()
        try:
            data = json.loads(p.read_text())
            if not isinstance(data, dict):
                raise ValueError("expected a JSON object")
            return BaseModelParams.from_dict(data)
        except ValueError as e:  # json.JSONDecodeError is a ValueError
            msg = f"invalid base model file {p}: {e}"
            if strict:
                raise ValueError(msg) from e
            warnings.warn(msg + "; using the defaults", stacklevel=2)
            return BaseModelParams()


@dataclass(frozen=True)
class MpcWeights:
    """Cost weights of the module docstring's ``J`` (running terms per second)."""

    ee: float = 2000.0  # 1/(m^2 s), a base that walks
    ee_terminal: float = 500.0  # 1/m^2
    q_dev: float = 0.05  # 1/(rad^2 s): deviation from the nominal posture
    omega: float = 0.5  # 1/((rad/s)^2 s), a base that walks
    # A base that stands (held at an anchor, or pinned): its trot rocks the hand by 1-2 cm
    # at 20-30 cm/s, and holding the hand still takes the shoulder about 0.5 rad/s with
    # the arm folded. At (ee, omega) a 1-cm error costs as much as that speed, and the plan
    # lets the hand ride the gait; with these it holds it. (ee_station, omega_station) =
    # (6000, 0.1) or (8000, 0.3) make plans after a target jump ask the heavy arm for
    # 114-118 Nm in their first interval.
    ee_station: float = 6000.0  # 1/(m^2 s)
    omega_station: float = 0.25  # 1/((rad/s)^2 s)
    omega_terminal: float = 2.0  # 1/(rad/s)^2
    alpha: float = 2e-3  # 1/((rad/s^2)^2 s), the pinned base (welded, or no walking policy)
    # 1/((rad/s^2)^2 s), a base that may walk: while it walks (alpha_walking), the arm's
    # accelerations are what shake it, so they cost more; while station keeping holds it
    # (alpha_station), the arm moves as fast as on a pinned base
    alpha_walking: float = 0.2
    alpha_station: float = 2e-3
    v_xy: float = 20.0  # 1/((m/s)^2 s): the base moves when the arm alone falls short
    w_z: float = 10.0  # 1/((rad/s)^2 s)
    cmd_rate_xy: float = 80.0  # 1/((m/s^2)^2 s): the command's rate, c_xy'
    cmd_rate_wz: float = 40.0  # 1/((rad/s^2)^2 s): c_wz'
    # Station keeping (``MpcConfig.station_keeping``): the base's distance from its anchor
    anchor_xy: float = 200.0  # 1/(m^2 s)
    anchor_yaw: float = 50.0  # 1/(rad^2 s)
    # The walking base's distance from its standoff (``MpcConfig.standoff``)
    standoff_xy: float = 200.0  # 1/(m^2 s)


@dataclass(frozen=True)
class MpcConfig:
    """Horizon, bounds and solver. ``mobile_base`` is the default of ``ArmMpc.mobile_base``
    (False pins the base command to zero: a welded or standing base; both QP variants are
    built, the flag picks one per tick). ``solver``: ``"rti"`` (the real-time scheme) or
    ``"ipopt"`` (the same NLP solved to convergence, for comparisons). ``torque_limit``,
    ``torque_margin``, ``torque_penalty``: the torque bound of the module docstring;
    ``compile_torque``: compile its rows to C (falls back to CasADi's virtual machine
    without a compiler); ``compile_qp``: the same for the QP's construction, built in a
    background thread while the virtual machine runs (``solvers.RtiSolver``); ``qp_*``:
    HPIPM's options.

    ``base_rest``: the pose the base model relaxes to (``ocp`` module docstring).
    ``"measured"``: the measured base height, roll and pitch, low-pass filtered with time
    constant ``base_rest_tau_s``, plus, with ``gait_ripple`` and a gait phase given to
    ``ArmMpc.step``, the ripple the gait adds at each phase (``base_motion``);
    ``"nominal"``: paper eq. 3 as written, ``h_des`` and a level base. ``gait_sway``:
    while the base stands (held at its anchor, or pinned), the end-effector sees it sway
    in x, y and yaw as the gait rocks it (``base_motion``; needs ``gait_ripple``).

    ``station_keeping``: while the target is within the arm's reach, a base that may walk
    is held at an anchor (``station``; ``settle_command``, ``anchor_short_m``), with the
    arm's acceleration weight ``MpcWeights.alpha_station`` and the tracking weights
    ``ee_station``, ``omega_station``. ``standoff``: while none is held,
    the walking base heads for a standoff from the target (``station``), weighted by
    ``MpcWeights.standoff_xy``.

    ``reseed``: when the plan's end stops more than ``reseed_short_m`` short of its target
    for ``reseed_after_s`` while the inverse kinematics reaches it (within
    ``reseed_reach_m``) from the plan's final base pose, the next tick starts from a joint
    path to that posture (``reseed``); at most once per ``reseed_cooldown_s``.
    ``reseed_transit``: the plan then follows that path to its end (``reseed.Transit``).
    Off by default: it frees an arm wound to its limits on a pinned base, but on a walking
    robot the heavy arm's sweep (seconds long, the end-effector far from any target)
    shakes the base.

    ``gait_offset``: while a gait clock runs and the base stands (held at its anchor, or
    pinned), the plan aims at the target less the end-effector error it left at the same
    point of earlier gait cycles (``gait_offset``), learned with ``gait_offset_gain``."""

    horizon_s: float = 1.0
    nodes: int = 20
    weights: MpcWeights = field(default_factory=MpcWeights)
    # The command's range. Straight, the policy's training range (|v_xy| <= 0.5): at 0.4
    # the farthest Experiment 1 targets (2.3-3.2 m from the base) are still walked to when
    # a 5-s hold ends. Turning, less: a base walking at full speed and full yaw rate
    # together falls on rough ground with the heavy arm, so at |w_z| = w_z_max the speed
    # is bounded by v_max_turning, on the ellipse
    # |c_xy|^2 + (v_max^2 - v_max_turning^2) (c_wz / w_z_max)^2 <= v_max^2.
    v_max: float = 0.5  # m/s, |v_xy|
    v_max_turning: float = 0.4  # m/s, |v_xy| at |w_z| = w_z_max
    w_z_max: float = 0.4  # rad/s
    cmd_acc_max: float = 0.8  # m/s^2, |c_x'|, |c_y'|
    cmd_yaw_acc_max: float = 1.5  # rad/s^2, |c_wz'|
    omega_max: float = C.ARM_VELOCITY_RAD_S
    alpha_max: float = C.ARM_ACCELERATION_RAD_S2
    limit_margin: float = 0.05  # rad inside the joint ranges
    ground_clearance: float = 0.05  # m above the ground estimate p_z - h_des (flat ground)
    mobile_base: bool = True
    solver: str = "rti"
    qp_iter_max: int = 12  # HPIPM interior-point iterations per QP (bounds the tail)
    qp_mu0: float = 100.0  # HPIPM initial barrier parameter
    qp_tol: float = 1e-6  # HPIPM exit tolerance on the complementarity (mode speed_abs)
    torque_limit: bool = True  # bound the planned inverse-dynamics torques (module doc)
    torque_margin: float = 0.7  # fraction of each arm drive's effort limit the plan may use
    torque_penalty: float = 1e4  # 1/(Nm s): L1 weight of the torque-bound slack
    compile_torque: bool = True  # compile the torque rows' RNEA + Jacobian to C (cached)
    compile_qp: bool = True  # compile the QP's construction to C, in the background (cached)
    base_rest: str = "measured"
    base_rest_tau_s: float = 0.5
    gait_ripple: bool = True
    gait_sway: bool = True
    station_keeping: bool = True
    standoff: bool = True
    settle_command: float = 0.05  # m/s and rad/s
    anchor_short_m: float = 0.02
    reseed: bool = True
    reseed_short_m: float = 0.04
    reseed_after_s: float = 0.8
    reseed_cooldown_s: float = 1.0
    reseed_reach_m: float = 0.01
    reseed_transit: bool = False
    gait_offset: bool = True
    gait_offset_gain: float = 0.1

    def __post_init__(self) -> None:
        if not self.horizon_s >= 1.0:
            raise ValueError(
                f"horizon_s must be >= 1.0 s (the wrench prediction reaches 0.8 s), "
                f"got {self.horizon_s}"
            )
        if not 4 <= self.nodes <= 200:
            raise ValueError(f"nodes must be in [4, 200], got {self.nodes}")
        if self.base_rest not in BASE_RESTS:
            raise ValueError(
                f"unknown base_rest {self.base_rest!r}; choose one of {list(BASE_RESTS)}"
            )
        if not 0.0 < self.base_rest_tau_s <= 60.0:
            raise ValueError(f"base_rest_tau_s must be in (0, 60] s, got {self.base_rest_tau_s}")
        if self.solver not in SOLVERS:
            raise ValueError(f"unknown solver {self.solver!r}; choose one of {list(SOLVERS)}")
        if not 0.0 < self.v_max_turning <= self.v_max:
            raise ValueError(
                f"v_max_turning must be in (0, v_max = {self.v_max}] m/s, got {self.v_max_turning}"
            )
        bounds = ("v_max", "w_z_max", "cmd_acc_max", "cmd_yaw_acc_max", "omega_max", "alpha_max")
        for name in bounds:
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.limit_margin < 0.5:
            raise ValueError(f"limit_margin must be in [0, 0.5) rad, got {self.limit_margin}")
        if not 0.0 < self.torque_margin <= 1.0:
            raise ValueError(f"torque_margin must be in (0, 1], got {self.torque_margin}")
        if not self.torque_penalty > 0.0:
            raise ValueError(f"torque_penalty must be > 0, got {self.torque_penalty}")
        if not 1 <= self.qp_iter_max <= 1000:
            raise ValueError(f"qp_iter_max must be in [1, 1000], got {self.qp_iter_max}")
        for name in ("reseed_short_m", "reseed_reach_m"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in (0, 1] m, got {getattr(self, name)}")
        for name in ("reseed_after_s", "reseed_cooldown_s"):
            if not 0.0 <= getattr(self, name) <= 60.0:
                raise ValueError(f"{name} must be in [0, 60] s, got {getattr(self, name)}")
        if not 0.0 < self.gait_offset_gain <= 1.0:
            raise ValueError(f"gait_offset_gain must be in (0, 1], got {self.gait_offset_gain}")
        for name in ("qp_mu0", "qp_tol"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")

    @property
    def dt(self) -> float:
        return self.horizon_s / self.nodes


class MpcStatus(enum.StrEnum):
    """What happened in a tick.

    ``OK``: one RTI step solved. ``TARGET_ADJUSTED``: solved, but the target was clamped
    into the workspace or had non-finite entries replaced. ``STATE_CLAMPED``: solved from a
    measured joint state outside the constraint set, clamped into it. ``FALLBACK``: the
    solve failed; the previous plan, shifted, is returned. ``INVALID_STATE``: the measured
    state was not finite; the previous plan (or a hold) is returned."""

    OK = "ok"
    TARGET_ADJUSTED = "target_adjusted"
    STATE_CLAMPED = "state_clamped"
    FALLBACK = "fallback"
    INVALID_STATE = "invalid_state"


@dataclass(frozen=True)
class MpcResult:
    """One tick's plan; times ``t`` are relative to ``t0`` (the tick's absolute time, s).

    Shapes (K = nodes, n = arm joints): ``t`` (K+1,); ``q``, ``qd`` (K+1, n) planned joint
    positions (rad) and velocities (rad/s); ``qdd`` (K, n) joint accelerations (rad/s^2)
    held over ``[t_k, t_k+1)``; ``base_pose`` (K+1, 6) planned ``[p, roll, pitch, yaw]``
    (world); ``target_w`` (K+1, 3) the (clamped) target the plan tracks (world);
    ``target_error_m`` the distance between the asked and the used target at ``t0``;
    ``base_cmd`` (3,) = ``(v_x, v_y, w_z)`` for the locomotion policy at ``t0`` (heading
    frame, m/s and rad/s; ``base_cmd_at`` gives it at later times); ``base_vel`` (K+1, 3)
    the base velocity the plan expects, ``base_cmd_plan`` (K+1, 3) the planned command
    and ``base_cmd_rate`` (K, 3) its rate, held over each interval; ``solve_time_s`` the
    whole tick (solver and bookkeeping, wall clock) and
    ``cpu_time_s`` the CPU time the tick's thread used (excludes preemption by other
    processes; NaN unless ``ArmMpc.measure_cpu_time``).
    """

    t0: float
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    base_pose: np.ndarray
    base_cmd: np.ndarray
    base_vel: np.ndarray
    base_cmd_plan: np.ndarray
    base_cmd_rate: np.ndarray
    target_w: np.ndarray
    target_error_m: float
    solve_time_s: float
    cpu_time_s: float
    status: MpcStatus
    message: str = ""
    anchor: np.ndarray | None = None  # (3,) the station-keeping anchor [x, y, yaw], if held
    standoff: np.ndarray | None = None  # (3,) where a walking base heads [x, y, yaw], if any
    load_kg: float = 0.0  # the known load in the hand the plan was made with
    ee_fn: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = field(
        default=None, repr=False, compare=False
    )
    tau_fn: Callable[[MpcResult], np.ndarray] | None = field(
        default=None, repr=False, compare=False
    )

    @property
    def ok(self) -> bool:
        """True when this tick's solve produced the plan (not a fallback)."""
        return self.status in (MpcStatus.OK, MpcStatus.TARGET_ADJUSTED, MpcStatus.STATE_CLAMPED)

    @cached_property
    def ee_w(self) -> np.ndarray:
        """(K+1, 3) planned end-effector positions (world), computed on first access."""
        if self.ee_fn is None:
            return np.full((self.t.shape[0], 3), np.nan)
        return self.ee_fn(self.base_pose, self.q)

    @cached_property
    def tau(self) -> np.ndarray:
        """(K, n) planned joint torques (Nm): the arm's inverse dynamics (base fixed,
        gravity from the planned roll and pitch, ``load_kg`` in the hand) at the start of
        each interval, ``RNEA(q_k, qd_k, qdd_k)``; computed on first access. With the
        torque bound on, ``|tau[0]| <= MpcConfig.torque_margin * effort`` for the bounded
        joints."""
        if self.tau_fn is None:
            return np.full(self.qdd.shape, np.nan)
        return self.tau_fn(self)

    def base_cmd_at(self, t_abs: float) -> np.ndarray:
        """The planned base command (3,) at absolute time ``t_abs``:
        ``c(t_k + s) = c_k + s c'_k``, continuous in time. Times are clamped to
        ``[t0, t0 + horizon]``; a non-finite time reads ``t0``."""
        dt = float(self.t[1] - self.t[0])
        K = self.base_cmd_rate.shape[0]
        ts = float(t_abs) - self.t0
        ts = min(max(ts if math.isfinite(ts) else 0.0, 0.0), float(self.t[-1]))
        k = min(int(ts / dt), K - 1)
        return self.base_cmd_plan[k] + (ts - k * dt) * self.base_cmd_rate[k]

    def joint_reference(self, t_abs: float | np.ndarray) -> tuple[np.ndarray, ...]:
        """The plan at absolute time(s) ``t_abs``: ``(q, qd, qdd)``, each (n,) for a scalar
        or (M, n) for M times. Exact for piecewise-constant accelerations:
        ``q(t_k + s) = q_k + s qd_k + s^2 qdd_k / 2``. Times are clamped to
        ``[t0, t0 + horizon]``; non-finite times read the plan's start."""
        dt = float(self.t[1] - self.t[0])
        K = self.qdd.shape[0]
        if np.ndim(t_abs) == 0:  # the controller's call, at physics rate: no arrays of times
            t = float(t_abs) - self.t0
            t = min(max(t if math.isfinite(t) else 0.0, 0.0), float(self.t[-1]))
            i = min(int(t / dt), K - 1)
            u = t - i * dt
            a0 = self.qdd[i]
            return self.q[i] + u * self.qd[i] + 0.5 * u * u * a0, self.qd[i] + u * a0, a0.copy()
        ts = np.atleast_1d(np.asarray(t_abs, dtype=float)) - self.t0
        ts = np.clip(np.where(np.isfinite(ts), ts, 0.0), 0.0, self.t[-1])
        k = np.minimum((ts / dt).astype(int), K - 1)
        s = (ts - k * dt)[:, None]
        a = self.qdd[k]
        q = self.q[k] + s * self.qd[k] + 0.5 * s * s * a
        qd = self.qd[k] + s * a
        return q, qd, a
