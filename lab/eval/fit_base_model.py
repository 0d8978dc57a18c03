"""Fit the MPC's first-order base model (paper eq. 3) to a trained locomotion policy.

    python -m lab.eval.fit_base_model --policy policies/runs/teacher_wrench_s0 [--write]

The MPC models the base as p_z' = -k1 (p_z - h_des), r_x' = -k2 r_x, r_y' = -k3 r_y. We
measure these on the policy: robots stand (zero command, flat ground, no other wrench),
and at t = 3 s a 0.3 s wrench pulse (not shown to the policy) displaces one coordinate:
a vertical force for p_z, a torque about x for roll, about y for pitch. After the pulse
we fit y(t) = y(0) exp(-k t) to the deviation by least squares on log|y| over the part of
the decay above the gait's own ripple (median-filtered over one gait cycle). h_des is the
mean standing base height above the ground before the pulse. ``--write`` stores the
result in ``policies/base_model.json``, where the MPC reads it.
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
PULSE_START, PULSE_LEN, DECAY_LEN = 3.0, 0.3, 2.0


def _env(n: int, seed: int) -> LocomotionEnv:
    cfg = make_env_config(num_envs=n, seed=seed, play=True, deterministic_spawn=True)
    cfg.terrain.mode = "plane"
    cfg.wrench.unobserved = False
    cfg.commands.resample_time = (1e9, 1e9)
    with contextlib.redirect_stdout(io.StringIO()):
        env = LocomotionEnv(cfg)
    env.command[:] = 0.0
    return env


def _smooth(y: np.ndarray, width: int) -> np.ndarray:
    """Running median over ``width`` samples along axis 0 (removes the trot ripple)."""
    pad = width // 2
    yp = np.pad(y, ((pad, pad), (0, 0)), mode="edge")
    return np.stack([np.median(yp[k : k + width], axis=0) for k in range(y.shape[0])])


def fit_decay(t: np.ndarray, y: np.ndarray, floor: float) -> float:
    """Rate k of y(t) ~ y0 exp(-k t), from samples with |y| > floor (least squares on log)."""
    keep = np.abs(y) > floor
    if keep.sum() < 5:
        return float("nan")
    A = np.stack([np.ones(keep.sum()), t[keep]], axis=-1)
    coef, *_ = np.linalg.lstsq(A, np.log(np.abs(y[keep])), rcond=None)
    return float(-coef[1])


def measure(policy: LoadedPolicy, seed: int = 0, magnitude: float = 1.0) -> dict:
    # 6 robots: +-Fz (height), +-Tx (roll), +-Ty (pitch)
    pulses = np.zeros((6, 6))
    pulses[0, 2], pulses[1, 2] = 150.0 * magnitude, -150.0 * magnitude
    pulses[2, 3], pulses[3, 3] = 40.0 * magnitude, -40.0 * magnitude
    pulses[4, 4], pulses[5, 4] = 60.0 * magnitude, -60.0 * magnitude
    env = _env(6, seed)

    def script(t: np.ndarray) -> np.ndarray:
        on = (t >= PULSE_START) & (t < PULSE_START + PULSE_LEN)
        return pulses * on[:, None]

    env.set_scripted_wrench(script, "hidden")
    obs = env.get_observations()
    log_t, log_y = [], []
    steps = round((PULSE_START + PULSE_LEN + DECAY_LEN) / env.dt)
    fell = np.zeros(6, dtype=bool)
    for _ in range(steps):
        obs, _, dones, extras = env.step(policy(obs))
        fell |= dones.numpy() & ~extras["time_outs"].numpy()
        s = env._last_inputs.state
        g = s.gravity_b  # (-sin(pitch), sin(roll)cos(pitch), ...) for small angles
        roll = np.arctan2(-g[:, 1], -g[:, 2])
        pitch = np.arcsin(np.clip(g[:, 0], -1.0, 1.0))
        log_t.append(env.time[0])
        log_y.append(np.stack([s.base_pos_w[:, 2], roll, pitch], axis=-1))
    t = np.array(log_t)
    y = np.array(log_y)  # (T, 6 robots, 3 coords)
    cycle = max(3, round(1.0 / (env.cfg.gait.base_frequency * env.dt)))
    before = (t > 1.0) & (t < PULSE_START)
    h_des = float(y[before, :, 0].mean())
    rest = y[before].mean(axis=0)  # (6, 3) pre-pulse level of each coordinate
    after = t >= PULSE_START + PULSE_LEN
    out: dict = {"h_des": h_des, "fell": fell.tolist()}
    for k, (name, robots) in enumerate(
        (("kappa_1", (0, 1)), ("kappa_2", (2, 3)), ("kappa_3", (4, 5)))
    ):
        rates = []
        for r in robots:
            dev = _smooth(y[:, r : r + 1, k] - rest[r, k], cycle)[:, 0]
            ripple = float(np.std(dev[before]))
            ta = t[after] - t[after][0]
            rates.append(fit_decay(ta, dev[after], floor=max(3.0 * ripple, 1e-4)))
        out[name] = float(np.nanmean(rates)) if np.any(np.isfinite(rates)) else float("nan")
        out[f"{name}_per_robot"] = rates
    return out


def main() -> None:
    p = argparse.ArgumentParser(description="fit kappa_1..3 and h_des of the MPC base model")
    p.add_argument("--policy", required=True)
    p.add_argument("--write", action="store_true", help=f"write {BASE_MODEL_PATH}")
    args = p.parse_args()
    torch.set_num_threads(1)
    policy = load_policy(args.policy)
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
