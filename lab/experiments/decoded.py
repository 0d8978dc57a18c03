"""Explicit wrench compensation (paper Sec. IV-F, Table I): the MPC's wrench prediction
against the student's own decoded wrench.

On flat ground with the heavy arm (3 kg end-effector), the MPC drops its end-effector cost
and instead tracks a commanded shoulder rotation theta_SH_ROT = pi/2 sin(omega t), the
other joints held at their rest posture (``MpcWeights.ee = 0`` and ``ee_station = 0``,
the joints' speed weighted as on a walking base, the posture weight ``Q_DEV``; the
commanded angle is the nominal posture ``ArmMpc.q_nominal`` at each tick).
The base has nothing to track, so the MPC commands it to stand still. Each seed of
``ours`` runs deployed as trained (``prediction``: the MPC's wrench prediction) and as
``decoded`` (its own decoded current external wrench at all five horizons), for omega in
{0, 2, 4, 5} rad/s, 60 s each (``--quick``: 5 s).

Figures: the mean base angular-velocity error |w - (0, 0, c_wz)| (base frame, rad/s) over
the time standing, the falls, and the mean time before a fall (the time run divided by
the falls; the run's length when it does not fall).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from lab.experiments.common import ExperimentContext, pick, run_jobs, spread
from lab.experiments.findings import Finding, cis_text, exceeds, judge
from lab.experiments.plotting import pyplot, save
from lab.experiments.stats import direction_only, worst

OMEGAS = (0.0, 2.0, 4.0, 5.0)  # rad/s
MODES = ("prediction", "decoded")
Q_DEV = 200.0  # 1/(rad^2 s): the posture weight that makes the joints follow the command


def shoulder_mpc_config():
    """The MPC's settings for the shoulder rotation: no end-effector cost, whether the base
    walks or stands, the joints' speed weighted alike in both, the posture at ``Q_DEV``."""
    import dataclasses

    from lab.control.mpc import MpcConfig, MpcWeights

    free = MpcWeights(ee=0.0, ee_terminal=0.0, ee_station=0.0, q_dev=Q_DEV)
    return MpcConfig(weights=dataclasses.replace(free, omega_station=free.omega))


def shoulder_job(policy: str, mode: str, omega: float, seconds: float) -> dict:
    """Shipped ``policy`` deployed with wrench input ``mode`` under the shoulder rotation
    of frequency ``omega`` for ``seconds`` (module docstring)."""
    import dataclasses

    from lab.deploy.sim import AlmaSim
    from lab.eval.soak import base_angular_velocity_b
    from lab.learning.manifest import available_policies

    sim = AlmaSim("heavy", "flat", mpc_config=shoulder_mpc_config())
    entry = dataclasses.replace(available_policies()[policy], wrench_input=mode)
    sim.use_policy(entry.load(), f"{policy} ({mode})")
    rest = sim.stack.mpc.q_nominal.copy()
    dt = sim.model.opt.timestep * sim.decimation
    err, falls = [], 0
    for k in range(round(seconds / dt)):
        t = k * dt
        q = rest.copy()
        q[0] = 0.5 * math.pi * math.sin(omega * t)
        sim.stack.mpc.q_nominal = q
        sim.step(sim.decimation)
        w = base_angular_velocity_b(sim) - np.array([0.0, 0.0, sim.command[2]])
        err.append(float(np.linalg.norm(w)))
        if sim.falls:
            falls += 1
            sim.reset()
            sim.stack.mpc.q_nominal = rest.copy()
    return {
        "ang_vel_error": float(np.mean(err)),
        "falls": falls,
        "mean_time_before_fall_s": seconds / falls if falls else seconds,
        "seconds": seconds,
    }


def run(ctx: ExperimentContext) -> dict:
    pols = pick(ctx, ("ours",))
    seconds = 5.0 if ctx.quick else 60.0
    jobs = [(p.name, m, w, seconds) for p in pols for w in OMEGAS for m in MODES]
    seed_of = {p.name: p.seed for p in pols}
    rows = [
        {"policy": name, "variant": m, "seed": seed_of[name], "omega": w, **res}
        for (name, m, w, _), res in zip(
            jobs, run_jobs(shoulder_job, jobs, ctx, "decoded"), strict=True
        )
    ]
    summary = {}
    for w in OMEGAS:
        for m in MODES:
            sel = [r for r in rows if r["omega"] == w and r["variant"] == m]
            summary[f"{w:g}:{m}"] = {
                "ang_vel_error": spread([r["ang_vel_error"] for r in sel]),
                "falls": int(sum(r["falls"] for r in sel)),
                "mean_time_before_fall_s": float(
                    np.mean([r["mean_time_before_fall_s"] for r in sel])
                ),
            }
    return {"omegas": list(OMEGAS), "seconds": seconds, "rows": rows, "summary": summary}


def findings(res: dict) -> list[Finding]:
    s = res["summary"]
    slow = [w for w in res["omegas"] if w <= 2.0]
    fast = [w for w in res["omegas"] if w > 2.0]

    def err(w: float, m: str) -> dict:
        return s[f"{w:g}:{m}"]["ang_vel_error"]

    close = [
        abs(err(w, "decoded")["mean"] / err(w, "prediction")["mean"] - 1.0) < 0.2 for w in slow
    ]
    better = [err(w, "prediction")["mean"] < err(w, "decoded")["mean"] for w in fast]
    gaps = [exceeds(err(w, "decoded"), err(w, "prediction")) for w in fast]
    fewer = [s[f"{w:g}:prediction"]["falls"] <= s[f"{w:g}:decoded"]["falls"] for w in fast]

    def line(ws: list[float]) -> str:
        return "; ".join(
            f"omega {w:g}: prediction {err(w, 'prediction')['mean']:.3f}, "
            f"decoded {err(w, 'decoded')['mean']:.3f} rad/s"
            for w in ws
        )

    falls = "; ".join(
        f"omega {w:g}: {s[f'{w:g}:prediction']['falls']} vs {s[f'{w:g}:decoded']['falls']} falls"
        for w in fast
    )
    return [
        Finding(
            "omega <= 2 rad/s: the decoded wrench tracks angular velocity about as well "
            "(within 20 %)",
            "",
            line(slow),
            worst(direction_only(c) for c in close) if close else direction_only(False),
        ),
        Finding(
            "omega > 2 rad/s: the prediction gives a smaller angular-velocity error",
            "",
            line(fast),
            judge(gaps, better),
            None,
            cis_text([f"omega {w:g}: decoded - prediction" for w in fast], gaps, "rad/s"),
        ),
        Finding(
            "omega > 2 rad/s: the prediction falls no more often",
            "",
            falls,
            worst(direction_only(f) for f in fewer) if fewer else direction_only(False),
        ),
    ]


def plot(res: dict, out: Path) -> None:
    plt = pyplot()
    s = res["summary"]
    fig, ax = plt.subplots(figsize=(5, 3.2))
    for m in MODES:
        ws = res["omegas"]
        mean = [s[f"{w:g}:{m}"]["ang_vel_error"]["mean"] for w in ws]
        ax.plot(ws, mean, "o-", label=m)
    ax.set_xlabel("shoulder frequency omega (rad/s)")
    ax.set_ylabel("base ang. velocity error (rad/s)")
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, out)
