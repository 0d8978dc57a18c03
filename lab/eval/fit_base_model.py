"""Fit the MPC's first-order base model (paper eq. 3) to a trained locomotion policy.

    python -m lab.eval.fit_base_model --policy policies/runs/teacher_wrench_s0 [--write]

The MPC models the base as p_z' = -k1 (p_z - h_des), r_x' = -k2 r_x, r_y' = -k3 r_y. We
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

import argparse
import contextlib
import io
import json
import time
from pathlib import Path

import numpy as np
import torch

from lab.envs.locomotion.config import make_env_config
from lab.envs.locomotion.env import LocomotionEnv
from lab.learning.policy import LoadedPolicy, load_policy

BASE_MODEL_PATH = Path(__file__).resolve().parent.parent.parent / "policies" / "base_model.json"
PULSE_STARTS = (3.0, 3.2, 3.4, 3.6)  # s, spread over a gait cycle (1 / 1.3 Hz)
PULSE_LEN, DECAY_LEN = 0.3, 1.5
# pulse per coordinate: Fz (N) for the height, Tx / Ty (Nm) for roll / pitch
PULSES = ((2, 150.0), (3, 40.0), (4, 60.0))


def _env(n: int, seed: int) -> LocomotionEnv:
    cfg = make_env_config(num_envs=n, seed=seed, play=True, deterministic_spawn=True)
    cfg.terrain.mode = "plane"
    cfg.wrench.unobserved = False
    cfg.commands.resample_time = (1e9, 1e9)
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


def main() -> None:
    p = argparse.ArgumentParser(description="fit kappa_1..3 and h_des of the MPC base model")
    p.add_argument("--policy", required=True)
    p.add_argument("--write", action="store_true", help=f"write {BASE_MODEL_PATH}")
    args = p.parse_args()
    torch.set_num_threads(1)
    try:
        policy = load_policy(args.policy)
    except ValueError as e:
        raise SystemExit(str(e)) from None
    res = measure(policy)
    print(json.dumps(res, indent=1))
    if args.write:
        kappas = [res["kappa_1"], res["kappa_2"], res["kappa_3"]]
        if not all(np.isfinite(kappas)) or any(k <= 0 for k in kappas) or any(res["fell"]):
            raise SystemExit("fit failed (a robot fell or a decay was not measurable): not written")
        record = {
            "kappa": kappas,
            "h_des": res["h_des"],
            "source": f"fitted by lab.eval.fit_base_model on {policy.path}",
            "date": time.strftime("%Y-%m-%d"),
        }
        BASE_MODEL_PATH.write_text(json.dumps(record, indent=1) + "\n")
        print(f"wrote {BASE_MODEL_PATH}")


if __name__ == "__main__":
    main()
