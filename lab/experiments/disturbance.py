"""End-effector tracking under a base disturbance (paper Sec. IV-D).

ALMA stands (the legs under the joint PD, no locomotion policy), the heavy arm holds its
end-effector at a fixed world target 0.6 m ahead of the base at 0.7 m height, and the base
is pushed along x by a square wave of +-``FORCE_N`` switching every second, for 20 s
(``--quick``: 6 s) after 2 s of settling. The MPC re-plans the arm against the measured
base pose. Figures: the RMS deviation in x of the base origin and of the end-effector from
their means, and the reduction 1 - EE / base. The paper reports 57 % on hardware, the base
pushed by hand.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lab.experiments.common import ExperimentContext, run_jobs
from lab.experiments.findings import Finding
from lab.experiments.plotting import pyplot, save
from lab.experiments.stats import direction_only

FORCE_N = 60.0  # N, the square wave's amplitude
PAPER_REDUCTION = 0.57


def disturbance_job(seconds: float) -> dict:
    from lab.deploy.sim import AlmaSim

    sim = AlmaSim("heavy", "flat", policy=None)
    base0 = sim.base_frame()[0]
    sim.set_target(base0 + np.array([0.6, 0.0, 0.7 - base0[2]]))
    steps_per_s = round(1.0 / (sim.model.opt.timestep * sim.decimation))
    sim.step(2 * steps_per_s * sim.decimation)  # settle
    base_x, ee_x = [], []
    for k in range(round(seconds)):
        f = FORCE_N if k % 2 == 0 else -FORCE_N
        sim.start_push(np.array([f, 0.0, 0.0]), 1.0)
        for _ in range(steps_per_s):
            sim.step(sim.decimation)
            base_x.append(float(sim.base_frame()[0][0]))
            ee_x.append(float(sim.ee_w[0]))
    b, e = np.asarray(base_x), np.asarray(ee_x)
    rms_b, rms_e = _rms_deviation(b), _rms_deviation(e)
    return {
        "base_rms_x_m": rms_b,
        "ee_rms_x_m": rms_e,
        "reduction": 1.0 - rms_e / rms_b,
        "falls": len(sim.falls),
        "base_x": b[::5].round(4).tolist(),
        "ee_x": e[::5].round(4).tolist(),
        "trace_dt_s": 5.0 / steps_per_s,
    }


def _rms_deviation(x: np.ndarray) -> float:
    """RMS deviation of ``x`` from its mean."""
    return float(np.sqrt(np.mean((x - x.mean()) ** 2)))


def run(ctx: ExperimentContext) -> dict:
    seconds = 6.0 if ctx.quick else 20.0
    (res,) = run_jobs(disturbance_job, [(seconds,)], ctx, "ee_disturbance")
    return {"force_N": FORCE_N, "seconds": seconds, **res, "paper_reduction": PAPER_REDUCTION}


def plot(res: dict, out: Path) -> None:
    plt = pyplot()
    b, e = np.asarray(res["base_x"]), np.asarray(res["ee_x"])
    t = np.arange(b.size) * res["trace_dt_s"]
    fig, ax = plt.subplots(figsize=(6, 3))
    ax.plot(t, 1e3 * (b - b.mean()), label="base x")
    ax.plot(t, 1e3 * (e - e.mean()), label="end-effector x")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("deviation from mean (mm)")
    ax.set_title(f"EE deviation {100 * res['reduction']:.0f} % below the base's", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, out)


def findings(res: dict) -> list[Finding]:
    r = res["reduction"]
    return [
        Finding(
            "the end-effector deviates less than the disturbed base (x)",
            "57 %",
            f"{100 * r:.0f} % (base RMS {1e3 * res['base_rms_x_m']:.0f} mm, EE "
            f"{1e3 * res['ee_rms_x_m']:.0f} mm)",
            direction_only(r > 0.0),
            r / PAPER_REDUCTION,
        )
    ]
