"""Response to one lateral step push, announced / reactive / hidden (paper Sec. IV-F).

    python -m lab.eval.push_response --policy policies/teacher --force 200 --out push.png

The same set-up as the push criterion of ``lab.eval.teacher`` (standing robot, force in
world +y for 1 s from t = 3 s, announced 1 s ahead), for one force: plots the base's
lateral position and roll against time for the three observation modes and prints the
lean before the onset (lateral shift between t = 2 s and the onset) and the largest
displacement from the pre-announcement position.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import tyro

from lab.eval.teacher import ANNOUNCE_S, PUSH_OFF_S, PUSH_ON_S, push_env
from lab.learning.policy import LoadedPolicy, load_policy

T_ON, T_OFF = PUSH_ON_S, PUSH_OFF_S
MODES = ("announced", "reactive", "hidden")


def push_response(policy: LoadedPolicy, force: float) -> dict[str, dict[str, np.ndarray]]:
    """Per mode: ``t`` (s), lateral position ``y`` (m, relative to t = 2 s) and ``roll``
    (rad) of the base after every policy step, and ``fell``."""
    out = {}
    for mode in MODES:
        env = push_env(np.array([force]), mode)
        obs = env.get_observations()
        ts, ys, rolls, fell = [], [], [], False
        for _ in range(round((T_OFF + 1.5) / env.dt)):
            obs, _, dones, extras = env.step(policy(obs))
            if bool(dones[0]):  # the env has reset the robot: the response ends here
                fell = not bool(extras["time_outs"][0])
                break
            s = env._last_inputs.state
            ts.append(float(env.time[0]))
            ys.append(float(s.base_pos_w[0, 1]))
            g = s.gravity_b[0]
            rolls.append(float(np.arctan2(g[1], -g[2])))
        t, y = np.array(ts), np.array(ys)
        y = y - y[np.argmin(np.abs(t - (T_ON - ANNOUNCE_S)))]
        out[mode] = {"t": t, "y": y, "roll": np.array(rolls), "fell": np.array(fell)}
    return out


def summary(resp: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, float]]:
    res = {}
    for mode, r in resp.items():
        t, y = r["t"], r["y"]
        on = np.argmin(np.abs(t - T_ON))
        win = (t >= T_ON - ANNOUNCE_S) & (t <= T_OFF + 1.0)
        res[mode] = {
            "lean_before_onset_m": float(y[on]),
            "roll_at_onset_deg": float(np.degrees(r["roll"][on])),
            "max_displacement_m": float(np.max(np.abs(y[win]))),
            "fell": bool(r["fell"]),
        }
    return res


@dataclass
class PushResponseArgs:
    """One lateral push, three observation modes."""

    policy: str  # a training run directory, checkpoint or shipped policy directory
    force: float = 200.0  # N, world +y, 0-1000
    out: str = "push_response.png"


def main() -> None:
    a = tyro.cli(PushResponseArgs)
    if not (np.isfinite(a.force) and 0.0 <= a.force <= 1000.0):
        raise SystemExit(f"--force must be in [0, 1000] N; got {a.force}")
    torch.set_num_threads(1)
    try:
        policy = load_policy(a.policy)
    except ValueError as e:
        raise SystemExit(str(e)) from None
    resp = push_response(policy, a.force)
    for mode, s in summary(resp).items():
        print(f"{mode:9s} lean before the onset {100 * s['lean_before_onset_m']:+.1f} cm, "
              f"roll at the onset {s['roll_at_onset_deg']:+.1f} deg, largest displacement "
              f"{100 * s['max_displacement_m']:.1f} cm{', FELL' if s['fell'] else ''}")  # fmt: skip
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for mode, colour in zip(MODES, ("tab:red", "tab:blue", "tab:gray"), strict=True):
        r = resp[mode]
        ax[0].plot(r["t"], 100 * r["y"], color=colour, label=mode)
        ax[1].plot(r["t"], np.degrees(r["roll"]), color=colour)
    for k in range(2):
        ax[k].axvspan(T_ON, T_OFF, color="orange", alpha=0.15)
        ax[k].axvspan(T_ON - ANNOUNCE_S, T_ON, color="green", alpha=0.08)
        ax[k].grid(alpha=0.3)
    ax[0].axhline(15.0, color="k", ls=":", lw=0.8)
    ax[0].set_ylabel("lateral base position (cm)")
    ax[1].set_ylabel("base roll (deg)")
    ax[1].set_xlabel("time (s); green: announced, orange: force acts")
    ax[0].set_title(f"{a.force:.0f} N lateral push, {policy.path.parent.name}")
    ax[0].legend()
    fig.tight_layout()
    fig.savefig(a.out, dpi=90)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
