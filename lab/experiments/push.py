"""The push test (paper Sec. IV-E) for every seed of ``ours``, ``instantaneous`` and
``no_wrench``, from the side (the paper's), the front and behind.

``lab.eval.teacher.announced_push`` in the training env on a plane: the same start pose
and gait phase for every force, a step force for 1 s announced 1 s ahead in the wrench
observation, forces 0-300 N in 10 N steps (``--quick``: 20 N steps), and the
largest force withstood without falling or moving 0.15 m from the pre-announcement
position. The paper's figures (side push): 150 N for ours, 170 % of the reactive
controller (instantaneous) and 208 % of the naive one (no_wrench).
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
FROM = {"side": "from the side", "front": "from the front", "behind": "from behind"}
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


def run(ctx: ExperimentContext) -> dict:
    pols = pick(ctx, VARIANTS)
    jobs = [(p.name, d, ctx.quick) for d in DIRECTIONS for p in pols]
    of = {p.name: p for p in pols}
    rows = [
        {"policy": name, "variant": of[name].variant, "seed": of[name].seed, "direction": d, **res}
        for (name, d, _), res in zip(jobs, run_jobs(push_job, jobs, ctx, "push"), strict=True)
    ]
    summary = {
        d: by_variant([r for r in rows if r["direction"] == d], "withstood_N") for d in DIRECTIONS
    }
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
        "paper": PAPER,
    }


def plot(res: dict, out: Path) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.4))
    grouped_bars(ax, {d: res["summary"][d] for d in DIRECTIONS}, VARIANTS)
    ax.axhline(PAPER["ours_N"], color="k", ls=":", lw=1, label="paper: ours, side")
    ax.set_xticks(range(len(DIRECTIONS)), [FROM[d] for d in DIRECTIONS])
    ax.set_ylabel("largest announced push withstood (N)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, out)


def findings(res: dict) -> list[Finding]:
    s, r = res["summary"]["side"], res["ratios"]
    out = []
    if "ours" in s:
        o, floor = s["ours"], 0.8 * PAPER["ours_N"]
        vals = seed_values(o)
        iv = combine([(1.0, vals)], const=-floor) if vals is not None else None
        out.append(
            Finding(
                "largest announced side push ours withstands (at least 80 % of the paper's)",
                "150 N",
                f"{o['mean']:.0f} N (seeds {o['min']:.0f}-{o['max']:.0f})",
                judge([iv], [o["mean"] >= floor]),
                o["mean"] / PAPER["ours_N"],
                ci_text(iv, "N", f"ours - {floor:.0f} N"),
            )
        )
    for other, key in (
        ("instantaneous", "ours_vs_instantaneous"),
        ("no_wrench", "ours_vs_no_wrench"),
    ):
        k = f"side:{key}"
        if k in r:
            iv = exceeds(s["ours"], s[other])
            out.append(
                Finding(
                    f"ours : {other}, side push",
                    f"{100 * PAPER[key]:.0f} %",
                    f"{100 * r[k]:.0f} %",
                    judge([iv], [r[k] > 1.0]),
                    r[k] / PAPER[key],
                    ci_text(iv, "N", f"ours - {other}"),
                )
            )
    for d in ("front", "behind"):
        sd = res["summary"][d]
        if "ours" in sd and "no_wrench" in sd:
            iv = exceeds(sd["ours"], sd["no_wrench"])
            out.append(
                Finding(
                    f"pushed {FROM[d]}: ours withstands more than no_wrench",
                    "(not in the paper)",
                    f"ours {sd['ours']['mean']:.0f} N, no_wrench {sd['no_wrench']['mean']:.0f} N",
                    judge([iv], [sd["ours"]["mean"] > sd["no_wrench"]["mean"]]),
                    None,
                    ci_text(iv, "N", "ours - no_wrench"),
                )
            )
    return out
