"""Dependency on the wrench observation (paper Sec. IV-H, Fig. 12).

For each horizon of the wrench observation (0.0, 0.2, ..., 0.8 s ahead) the policy runs in
the training environment (its terrains, the generator's full wrench distribution, held
commands) with that horizon occluded (``lab.learning.occlusion.occlude_wrench``, the code
path of the app's sliders), once with all five occluded at once, and once without
occlusion, each from ``ENV_SEEDS`` env seeds (the robots' terrains, spawns and wrenches;
every condition sees the same ones). The figure is the mean step reward over all robots
and steps, and its drop against the unoccluded run of the same env seed (in % of it),
averaged over the env seeds: one value per policy seed. One hour of robot time per run:
60 robots x 60 s (``--quick``: 8 robots x 5 s, one env seed). The paper's ordering:
occluding 0.0 s and 0.2 s costs the most, and 0.8 s more than 0.4 s and 0.6 s.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lab.experiments.common import ExperimentContext, pick, run_jobs, spread
from lab.experiments.findings import Finding, cis_text, exceeds, judge, seed_values
from lab.experiments.plotting import pyplot, save, whiskers
from lab.experiments.stats import mean_interval
from lab.wrench import HORIZONS_S

ALL = len(HORIZONS_S)  # the condition that occludes every horizon
CONDITIONS = (-1, 0, 1, 2, 3, 4, ALL)  # -1: nothing occluded, else the occluded horizon
ENV_SEEDS = (0, 1, 2)


def size(quick: bool) -> tuple[int, float]:
    """Robots and seconds per run."""
    return (8, 5.0) if quick else (60, 60.0)


def occlusion_job(policy: str, horizon: int, quick: bool, env_seed: int = 0) -> dict:
    """Mean step reward of shipped ``policy`` with ``horizon`` occluded (-1: none; ``ALL``:
    every one) in the env of ``env_seed``."""
    import torch

    from lab.eval.teacher import make_env
    from lab.learning.manifest import available_policies
    from lab.learning.occlusion import occlude_wrench

    pol = available_policies()[policy].load()
    n, seconds = size(quick)
    env = make_env(num_envs=n, seed=env_seed)
    torch.manual_seed(env_seed)
    rng = np.random.default_rng(env_seed)
    occluded = [] if horizon < 0 else list(range(ALL)) if horizon == ALL else [horizon]
    obs = env.get_observations()
    total, count, falls = 0.0, 0, 0
    for _ in range(round(seconds / env.dt)):
        occlude_wrench(obs, pol, occluded, rng)
        obs, rew, dones, extras = env.step(pol(obs))
        total += float(rew.sum())
        count += rew.numel()
        falls += int((dones & ~extras["time_outs"]).sum())
        if bool(dones.any()):
            pol.reset(dones)
    return {"mean_step_reward": total / count, "falls": falls, "robot_seconds": n * seconds}


def _label(h: int) -> str:
    return "none" if h < 0 else "all" if h == ALL else f"{HORIZONS_S[h]:.1f}"


def run(ctx: ExperimentContext) -> dict:
    pols = pick(ctx, ("ours",))
    env_seeds = ENV_SEEDS[:1] if ctx.quick else ENV_SEEDS
    # a job of env seed 0 keeps the key it had before env seeds were varied
    jobs = [(p.name, h, ctx.quick, *((e,) if e else ()))
            for p in pols for e in env_seeds for h in CONDITIONS]  # fmt: skip
    seed_of = {p.name: p.seed for p in pols}
    rows = [
        {"policy": job[0], "seed": seed_of[job[0]], "env_seed": job[3] if len(job) > 3 else 0,
         "occluded_s": _label(job[1]), **res}
        for job, res in zip(jobs, run_jobs(occlusion_job, jobs, ctx, "occlusion"), strict=True)
    ]  # fmt: skip
    summary = {k: spread(v) for k, v in _drops(rows, [p.name for p in pols]).items()}
    horizons = [k for k in summary if k != "all"]
    order = sorted(horizons, key=lambda k: -summary[k]["mean"])
    d = {k: summary[k]["mean"] for k in summary}
    checks = {
        "0.0_and_0.2_cost_most": set(order[:2]) == {"0.0", "0.2"},
        "0.8_above_0.4_and_0.6": d["0.8"] > max(d["0.4"], d["0.6"]),
    }
    return {
        "robots_seconds": size(ctx.quick),
        "env_seeds": list(env_seeds),
        "rows": rows,
        "drop_percent": summary,
        "order": order,
        "paper_checks": checks,
    }


def _drops(rows: list[dict], policies: list[str]) -> dict[str, list[float]]:
    """Per occluded condition, each policy's mean-step-reward drop against its unoccluded
    run of the same env seed, in % of it, averaged over the env seeds."""
    drops: dict[str, list[float]] = {}
    for name in policies:
        mine = [r for r in rows if r["policy"] == name]
        per: dict[str, list[float]] = {}
        for e in sorted({r.get("env_seed", 0) for r in mine}):
            got = {r["occluded_s"]: r["mean_step_reward"] for r in mine
                   if r.get("env_seed", 0) == e}  # fmt: skip
            base = got["none"]
            for k, v in got.items():
                if k != "none":
                    per.setdefault(k, []).append(100.0 * (base - v) / abs(base))
        for k, v in per.items():
            drops.setdefault(k, []).append(float(np.mean(v)))
    return drops


def plot(res: dict, out: Path) -> None:
    plt = pyplot()
    s = res["drop_percent"]
    keys = [f"{h:.1f}" for h in HORIZONS_S] + (["all"] if "all" in s else [])
    mean = [s[k]["mean"] for k in keys]
    fig, ax = plt.subplots(figsize=(5.5, 3.2))
    ax.bar(keys, mean, yerr=whiskers([s[k] for k in keys]), capsize=3, color="tab:red")
    ax.set_xlabel("occluded horizon (s ahead; all: the five at once)")
    ax.set_ylabel("mean step-reward drop (%)")
    ax.grid(axis="y", alpha=0.3)
    save(fig, out)


def findings(res: dict) -> list[Finding]:
    """The paper's three readings of Fig. 12, each judged on the 95 % intervals over
    seeds of the drops (against zero) or of their differences."""
    every = res["drop_percent"]
    d = {k: v for k, v in every.items() if k != "all"}
    ours = ", ".join(f"{k} s {d[k]['mean']:.1f} %" for k in sorted(d))
    c = res["paper_checks"]
    top, rest = ("0.0", "0.2"), [k for k in d if k not in ("0.0", "0.2")]

    def drop(k: str):
        v = seed_values(d[k])
        return None if v is None else mean_interval(v)

    costs = [drop(k) for k in sorted(d)]
    pairs = [(a, b) for a in top for b in rest]
    above = [exceeds(d[a], d[b]) for a, b in pairs]
    late = [exceeds(d["0.8"], d[k]) for k in ("0.4", "0.6")]
    return [
        Finding(
            "occluding any horizon lowers the mean step reward",
            "",
            ours,
            judge(costs, [d[k]["mean"] > 0.0 for k in sorted(d)]),
            ci=cis_text([f"{k} s" for k in sorted(d)], costs, "%"),
        ),
        Finding(
            "occluding 0.0 s and 0.2 s ahead costs the most reward",
            "",
            ours,
            judge(above, [c["0.0_and_0.2_cost_most"]]),
            ci=cis_text([f"{a} - {b} s" for a, b in pairs], above, "%"),
        ),
        Finding(
            "occluding 0.8 s costs more than 0.4 s and 0.6 s",
            "",
            f"0.8 s {d['0.8']['mean']:.1f} %, 0.4 s {d['0.4']['mean']:.1f} %, "
            f"0.6 s {d['0.6']['mean']:.1f} %",
            judge(late, [c["0.8_above_0.4_and_0.6"]]),
            ci=cis_text(["0.8 - 0.4 s", "0.8 - 0.6 s"], late, "%"),
        ),
        *_all_finding(every),
    ]


def _all_finding(drops: dict) -> list[Finding]:
    """Occluding the five horizons at once against the costliest single one."""
    if "all" not in drops:
        return []
    top = max((k for k in drops if k != "all"), key=lambda k: drops[k]["mean"])
    iv = exceeds(drops["all"], drops[top])
    return [
        Finding(
            "occluding all five horizons at once costs more than the costliest one alone",
            "(not in the paper)",
            f"all {drops['all']['mean']:.1f} %, {top} s {drops[top]['mean']:.1f} %",
            judge([iv], [drops["all"]["mean"] > drops[top]["mean"]]),
            ci=cis_text([f"all - {top} s"], [iv], "%"),
        )
    ]
