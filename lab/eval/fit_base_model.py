"""Fit the MPC's first-order base model (paper eq. 3) to a trained locomotion policy.

    python -m lab.eval.fit_base_model --policy policies/runs/teacher_wrench_s0 [--write]

The MPC models the base as p_z' = -k1 (p_z - h_des), r_x' = -k2 r_x, r_y' = -k3 r_y, and
its horizontal velocity and yaw rate as following the command with a first-order lag,
v' = kappa_v (c_xy - v), w_z' = kappa_w (c_wz - w_z) (``measure_velocity``: command steps
from standing, fitted the same way). For k1..k3 we
measure these on the policy's responses to a short wrench pulse (not shown to the
policy) that displaces one coordinate: a vertical force for p_z, a torque about x for
roll, about y for pitch, both signs, each at four times spread over a gait cycle. All
robots start identically (same pose, same gait phase, flat ground, zero command), and one
robot gets no pulse: the simulation is deterministic, so the difference between a pulsed
robot and that control is the pulse's response alone, without the trot's own ripple.
After the pulse we fit y(t) = y(0) exp(-k t) by least squares on log|y|, from the end of
the pulse until the response falls below a tenth of its start or changes sign, on the
mean of a coordinate's eight responses normalised by their start (the per-pulse rates,
which vary with the gait phase the pulse meets, are printed too). h_des is the control robot's
mean base height above the ground while it stands. ``--write`` stores the result in
``policies/base_model.json``, where the MPC reads it.
"""

from __future__ import annotations

import contextlib
import io
import json
import time
from dataclasses import dataclass

import numpy as np
import torch
import tyro

from lab.envs.locomotion.config import make_env_config
from lab.envs.locomotion.env import LocomotionEnv
from lab.learning.policy import LoadedPolicy, load_policy
from lab.paths import BASE_MODEL_PATH

PULSE_STARTS = (3.0, 3.2, 3.4, 3.6)  # s, spread over a gait cycle (1 / 1.3 Hz)
PULSE_LEN, DECAY_LEN = 0.3, 1.5
# pulse per coordinate: Fz (N) for the height, Tx / Ty (Nm) for roll / pitch
PULSES = ((2, 150.0), (3, 40.0), (4, 60.0))


def _env(n: int, seed: int) -> LocomotionEnv:
    cfg = make_env_config(num_envs=n, seed=seed, play=True, deterministic_spawn=True)
    cfg.terrain.mode = "plane"
    cfg.wrench.unobserved = False
    cfg.commands.changing_prob = 0.0
    cfg.commands.held_time = (1e9, 1e9)
    with contextlib.redirect_stdout(io.StringIO()):
        env = LocomotionEnv(cfg)
    env.command[:] = 0.0
    return env


def fit_decay(t: np.ndarray, y: np.ndarray, min_fraction: float = 0.1) -> float:
    """Rate k of y(t) ~ y(0) exp(-k t) (t from 0), by least squares on log|y| over the
    samples until |y| first drops below ``min_fraction`` |y(0)| or changes sign; NaN with
    fewer than 3 such samples (a decay faster than ~50 1/s at 50 Hz)."""
    if y.size == 0 or y[0] == 0.0:
        return float("nan")
    keep = (np.sign(y) == np.sign(y[0])) & (np.abs(y) >= min_fraction * abs(y[0]))
    n = int(np.argmin(keep)) if not keep.all() else keep.size
    if n < 3:
        return float("nan")
    A = np.stack([np.ones(n), t[:n]], axis=-1)
    coef, *_ = np.linalg.lstsq(A, np.log(np.abs(y[:n])), rcond=None)
    return float(-coef[1])


def measure(policy: LoadedPolicy, seed: int = 0) -> dict:
    """Responses and fitted rates (see the module docstring)."""
    cases = [
        (k, sign * mag, t0) for k, mag in PULSES for sign in (1.0, -1.0) for t0 in PULSE_STARTS
    ]
    n = len(cases) + 1  # the last robot is the control
    pulses = np.zeros((n, 6))
    starts = np.full(n, np.inf)
    for r, (k, value, t0) in enumerate(cases):
        pulses[r, k], starts[r] = value, t0
    env = _env(n, seed)

    def script(t: np.ndarray) -> np.ndarray:
        on = (t >= starts) & (t < starts + PULSE_LEN)
        return pulses * on[:, None]

    env.set_scripted_wrench(script, "hidden")
    obs = env.get_observations()
    log_t, log_y = [], []
    steps = round((max(PULSE_STARTS) + PULSE_LEN + DECAY_LEN) / env.dt)
    fell = np.zeros(n, dtype=bool)
    for _ in range(steps):
        # one robot at a time: a batched matmul may round rows differently by position,
        # and the trot amplifies that into centimetres, which would blur the differences
        act = torch.cat([policy(obs[i : i + 1]) for i in range(n)])
        obs, _, dones, extras = env.step(act)
        fell |= dones.numpy() & ~extras["time_outs"].numpy()
        s = env._last_inputs.state
        g = s.gravity_b  # (-sin(pitch), sin(roll)cos(pitch), ...) for small angles
        roll = np.arctan2(-g[:, 1], -g[:, 2])
        pitch = np.arcsin(np.clip(g[:, 0], -1.0, 1.0))
        log_t.append(env.time[0])
        log_y.append(np.stack([s.base_pos_w[:, 2], roll, pitch], axis=-1))
    t = np.array(log_t)
    y = np.array(log_y)  # (T, n robots, 3 coords)
    dev = y[:, :-1] - y[:, -1:]  # pulsed minus control
    before = t < min(PULSE_STARTS)
    standing = (t > 1.0) & before
    out: dict = {
        "h_des": float(y[standing, -1, 0].mean()),
        "fell": fell.tolist(),
        "pre_pulse_difference": float(np.abs(dev[before]).max()),
    }
    for c, name in enumerate(("kappa_1", "kappa_2", "kappa_3")):
        rates, curves = [], []
        for r, (k, _, t0) in enumerate(cases):
            if PULSES[c][0] != k:
                continue
            after = np.flatnonzero(t >= t0 + PULSE_LEN - 1e-9)[: round(DECAY_LEN / env.dt)]
            resp = dev[after, r, c]
            rates.append(fit_decay(t[after] - t[after][0], resp))
            if resp[0] != 0.0:
                curves.append(resp / resp[0])
        # the rate of the mean normalised response (the eight responses differ with the
        # gait phase the pulse meets; their mean is the smoother curve to fit)
        mean_curve = np.mean(curves, axis=0) if curves else np.zeros(0)
        out[name] = fit_decay(np.arange(mean_curve.size) * env.dt, mean_curve)
        out[f"{name}_per_pulse"] = [round(float(v), 4) for v in rates]
    return out


STEP_STARTS = (2.0, 2.2, 2.4, 2.6)  # s, spread over a gait cycle
STEP_LEN = 2.0  # s of response fitted after each command step
STEP_SIZE = 0.3  # m/s on v_x, v_y; rad/s on w_z


def measure_velocity(policy: LoadedPolicy, seed: int = 0) -> dict:
    """Rates ``kappa_v``, ``kappa_w`` at which the base follows a command step: robots
    standing under a zero command get a step of +-``STEP_SIZE`` on one of v_x, v_y, w_z at
    one of four times; the response is the difference to an unstepped control robot
    (deterministic, so the trot's ripple cancels), and ``e(t) = 1 - v(t) / c`` of the mean
    normalised response is fitted as ``exp(-kappa t)`` (``fit_decay``). v_x and v_y share
    ``kappa_v``: their responses are averaged."""
    cases = [(c, sign, t0) for c in range(3) for sign in (1.0, -1.0) for t0 in STEP_STARTS]
    n = len(cases) + 1
    env = _env(n, seed)
    env.set_scripted_wrench(lambda t: np.zeros((t.shape[0], 6)), "hidden")
    obs = env.get_observations()
    log_t, log_v = [], []
    fell = np.zeros(n, dtype=bool)
    for _ in range(round((max(STEP_STARTS) + STEP_LEN) / env.dt)):
        for r, (c, sign, t0) in enumerate(cases):
            if abs(env.time[r] - t0) < 1e-9:
                env.command[r, c] = sign * STEP_SIZE
        act = torch.cat([policy(obs[i : i + 1]) for i in range(n)])  # see ``measure``
        obs, _, dones, extras = env.step(act)
        fell |= dones.numpy() & ~extras["time_outs"].numpy()
        s = env._last_inputs.state
        log_t.append(env.time[0])
        log_v.append(np.concatenate([s.lin_vel_b[:, 0:2], s.ang_vel_b[:, 2:3]], axis=-1))
    t, v = np.array(log_t), np.array(log_v)  # (T,), (T, n, 3)
    dev = v[:, :-1] - v[:, -1:]
    out: dict = {"fell_velocity": fell.tolist()}
    curves: dict[int, list[np.ndarray]] = {0: [], 1: [], 2: []}
    for r, (c, sign, t0) in enumerate(cases):
        after = np.flatnonzero(t >= t0 + env.dt - 1e-9)[: round(STEP_LEN / env.dt)]
        curves[c].append(1.0 - dev[after, r, c] / (sign * STEP_SIZE))
    t_fit = np.arange(1, round(STEP_LEN / env.dt) + 1) * env.dt  # the first sample is dt in
    for name, comps in (("kappa_v", (0, 1)), ("kappa_w", (2,))):
        mean = np.mean([cv for c in comps for cv in curves[c]], axis=0)
        # e(0) = 1 by definition: fit e from t = 0 with that point prepended
        out[name] = fit_decay(np.concatenate([[0.0], t_fit]), np.concatenate([[1.0], mean]))
        out[f"{name}_steady_state"] = float(1.0 - mean[-round(0.5 / env.dt) :].mean())
    return out


@dataclass
class FitBaseModelArgs:
    """Fit kappa_1..3 and h_des of the MPC base model."""

    policy: str  # a training run directory, checkpoint or shipped policy directory
    write: bool = False  # write policies/base_model.json (where the MPC reads it)


def main() -> None:
    args = tyro.cli(FitBaseModelArgs)
    torch.set_num_threads(1)
    try:
        policy = load_policy(args.policy)
    except ValueError as e:
        raise SystemExit(str(e)) from None
    res = measure(policy)
    res.update(measure_velocity(policy))
    print(json.dumps(res, indent=1))
    if args.write:
        kappas = [res["kappa_1"], res["kappa_2"], res["kappa_3"], res["kappa_v"], res["kappa_w"]]
        bad = any(res["fell"]) or any(res["fell_velocity"])
        if not all(np.isfinite(kappas)) or any(k <= 0 for k in kappas) or bad:
            raise SystemExit("fit failed (a robot fell or a decay was not measurable): not written")
        record = {
            "kappa": kappas[:3],
            "h_des": res["h_des"],
            "kappa_v": res["kappa_v"],
            "kappa_w": res["kappa_w"],
            "source": f"fitted by lab.eval.fit_base_model on {policy.path}",
            "date": time.strftime("%Y-%m-%d"),
        }
        BASE_MODEL_PATH.write_text(json.dumps(record, indent=1) + "\n")
        print(f"wrote {BASE_MODEL_PATH}")


if __name__ == "__main__":
    main()
