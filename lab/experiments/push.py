"""The push test (paper Sec. IV-E) for every seed of ``ours``, ``instantaneous`` and
``no_wrench``, from the side (the paper's), the front and behind.

``lab.eval.teacher.announced_push`` in the training env on a plane: the same start pose
and gait phase for every force, a step force for 1 s announced 1 s ahead in the wrench
observation, forces 0-300 N in 10 N steps (``--quick``: 20 N steps), and the
largest force withstood without falling or moving 0.15 m from the pre-announcement
position. The paper's figures (side push): 150 N for ours, 170 % of the reactive
controller (instantaneous) and 208 % of the naive one (no_wrench).

The same push in the deployed loop (``lab.eval.deployed_push``): the app's loop with the
heavy arm, the MPC and its wrench prediction running, the robot standing; from the side,
the front, behind and the two front diagonals, in 10 N steps (``--quick``: from the side
only, 50 N steps).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lab.experiments.common import ExperimentContext, by_variant, pick, run_jobs
from lab.experiments.findings import Finding, ci_text, exceeds, judge, seed_values
from lab.experiments.plotting import grouped_bars, pyplot, save
from lab.experiments.stats import combine

VARIANTS = ("ours", "instantaneous", "no_wrench")
DIRECTIONS = ("side", "front", "behind")
DEPLOYED_DIRECTIONS = ("side", "front", "behind", "front_left", "front_right")
FROM = {"side": "from the side", "front": "from the front", "behind": "from behind",
        "front_left": "from the front left", "front_right": "from the front right"}  # fmt: skip
PAPER = {"ours_N": 150.0, "ours_vs_instantaneous": 1.70, "ours_vs_no_wrench": 2.08}


def forces(quick: bool) -> np.ndarray:
    return np.arange(0.0, 301.0, 20.0) if quick else np.arange(0.0, 301.0, 10.0)


def push_job(policy: str, direction: str, quick: bool) -> dict:
    """The announced push of ``direction`` on ``forces(quick)`` for shipped ``policy``."""
    from lab.eval.teacher import announced_push
    from lab.learning.manifest import available_policies

    pol = available_policies()[policy].load()
    r = announced_push(pol, "announced", forces(quick), seed=0, direction=direction)
    return {
        "withstood_N": r["max_force_withstood_N"],
        "fell": r["fell"],
        "max_deviation_m": r["max_lateral_deviation_m"],
    }


def deployed_job(policy: str, direction: str, quick: bool) -> dict:
    """The deployed loop's ladder of ``direction`` for shipped ``policy`` (heavy arm)."""
    from lab.eval.deployed_push import deployed_push

    (r,) = deployed_push(policy, (direction,), "heavy", step_n=50.0 if quick else 10.0)
    return {
        "withstood_N": r.withstood_n,
        "forces_N": [t.force_n for t in r.trials],
        "fell": [t.fell for t in r.trials],
        "max_deviation_m": [round(t.deviation_m, 3) for t in r.trials],
    }


def run(ctx: ExperimentContext) -> dict:
    pols = pick(ctx, VARIANTS)
    jobs = [(p.name, d, ctx.quick) for d in DIRECTIONS for p in pols]
    of = {p.name: p for p in pols}

    def row(name: str, d: str, res: dict) -> dict:
        return {"policy": name, "variant": of[name].variant, "seed": of[name].seed,
                "direction": d, **res}  # fmt: skip

    rows = [
        row(name, d, res)
        for (name, d, _), res in zip(jobs, run_jobs(push_job, jobs, ctx, "push"), strict=True)
    ]
    summary = {
        d: by_variant([r for r in rows if r["direction"] == d], "withstood_N") for d in DIRECTIONS
    }
    dirs = ("side",) if ctx.quick else DEPLOYED_DIRECTIONS
    djobs = [(p.name, d, ctx.quick) for d in dirs for p in pols]
    done = run_jobs(deployed_job, djobs, ctx, "push")
    drows = [row(name, d, res) for (name, d, _), res in zip(djobs, done, strict=True)]
    deployed = {d: by_variant([r for r in drows if r["direction"] == d], "withstood_N")
                for d in dirs}  # fmt: skip
    ratios = {}
    for d in DIRECTIONS:
        s = summary[d]
        for other in ("instantaneous", "no_wrench"):
            if "ours" in s and other in s and s[other]["mean"] > 0:
                ratios[f"{d}:ours_vs_{other}"] = s["ours"]["mean"] / s[other]["mean"]
    return {
        "forces_N": forces(ctx.quick).tolist(),
        "rows": rows,
        "summary": summary,
        "ratios": ratios,
        "deployed_rows": drows,
        "deployed": deployed,
        "paper": PAPER,
    }


def plot(res: dict, out: Path) -> None:
    plt = pyplot()
    panels = [("training env", res["summary"])]
    if res.get("deployed"):
        panels.append(("deployed loop (heavy arm, MPC)", res["deployed"]))
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 3.6), squeeze=False)
    for ax, (title, summary) in zip(axes[0], panels, strict=True):
        dirs = list(summary)
        variants = [v for v in VARIANTS if any(v in summary[d] for d in dirs)]
        grouped_bars(ax, {d: summary[d] for d in dirs}, variants)
        ax.axhline(PAPER["ours_N"], color="k", ls=":", lw=1, label="paper: ours, side")
        ax.set_xticks(range(len(dirs)), [FROM[d].replace("from the ", "") for d in dirs],
                      fontsize=8)  # fmt: skip
        ax.set_title(title, fontsize=10)
        ax.set_ylabel("largest announced push withstood (N)")
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].legend(fontsize=8)
    save(fig, out)


def findings(res: dict) -> list[Finding]:
    return [*_claims(res["summary"], ""), *_claims(res.get("deployed") or {}, "deployed loop: ")]


def _claims(summary: dict, where: str) -> list[Finding]:
    """On ``summary`` (per direction, per variant): the paper's side-push claims (ours
    withstands at least 80 % of its 150 N; its ratios to instantaneous and no_wrench),
    and ours against no_wrench from every other direction; ``where`` names the loop."""
    out = []
    s = summary.get("side", {})
    if "ours" in s:
        o, floor = s["ours"], 0.8 * PAPER["ours_N"]
        vals = seed_values(o)
        iv = combine([(1.0, vals)], const=-floor) if vals is not None else None
        out.append(
            Finding(
                f"{where}largest announced side push ours withstands (at least 80 % of the "
                "paper's)",
                "150 N",
                f"{o['mean']:.0f} N (seeds {o['min']:.0f}-{o['max']:.0f})",
                judge([iv], [o["mean"] >= floor]),
                o["mean"] / PAPER["ours_N"],
                ci_text(iv, "N", f"ours - {floor:.0f} N"),
            )
        )
    for other, key in (("instantaneous", "ours_vs_instantaneous"),
                       ("no_wrench", "ours_vs_no_wrench")):  # fmt: skip
        if "ours" in s and other in s and s[other]["mean"] > 0:
            r = s["ours"]["mean"] / s[other]["mean"]
            iv = exceeds(s["ours"], s[other])
            out.append(
                Finding(
                    f"{where}ours : {other}, side push",
                    f"{100 * PAPER[key]:.0f} %",
                    f"{100 * r:.0f} %",
                    judge([iv], [r > 1.0]),
                    r / PAPER[key],
                    ci_text(iv, "N", f"ours - {other}"),
                )
            )
    for d, sd in summary.items():
        if d == "side" or not ("ours" in sd and "no_wrench" in sd):
            continue
        iv = exceeds(sd["ours"], sd["no_wrench"])
        out.append(
            Finding(
                f"{where}pushed {FROM[d]}: ours withstands more than no_wrench",
                "(not in the paper)",
                f"ours {sd['ours']['mean']:.0f} N, no_wrench {sd['no_wrench']['mean']:.0f} N",
                judge([iv], [sd["ours"]["mean"] > sd["no_wrench"]["mean"]]),
                None,
                ci_text(iv, "N", "ours - no_wrench"),
            )
        )
    return out
