"""End-effector tracking in the app's loop (paper Sec. IV-B, IV-C, IV-G).

Every run is ``lab.eval.soak.run_soak``: ``AlmaSim`` with the MPC, the wrench prediction,
the policy and the simulated arm, as in the app. The metrics (paper Fig. 9-11) are the mean
|base tilt| (deg), the mean roll / pitch rate magnitude (rad/s) and the mean base velocity
tracking error (m/s); falls per hour and the mean distance of the base from its spawn point
are logged beside them. The reference's random targets come from reference seed 0 for every
policy, so policies and seeds face the same targets.

- ``ee_random`` (Experiment 1): rough terrain, heavy arm, a random target every 5 s in a
  3 x 3 m square at U(0.6, 1.1) m; 30 simulated minutes per policy (``--quick``: 2, and
  only ``ours`` and ``no_wrench`` unless ``--policies`` names others).
- ``ee_sine`` (Experiment 2): flat ground, heavy arm, p = [0.5, 0.5 sin(t/0.6), 1.1] m;
  5 minutes (``--quick``: 0.5).
- ``arm_configs``: Experiment 2 with the light, long and heavy arms, ``ours`` against
  ``no_wrench``, zero-shot; 5 minutes (``--quick``: 20 s).
- ``mismatch``: Experiment 1 with a payload at the end-effector that neither the MPC nor
  the wrench prediction knows, ``ours`` against ``no_unobserved``: the paper's 1 kg for
  30 minutes, and beside it 3 kg, and each with an unannounced 60 N push in every hold
  (``run_soak``'s ``push_n``) so that the base's acceleration matters, 10 minutes each
  (``--quick``: 1 kg, 1 minute).
"""

from __future__ import annotations

from pathlib import Path

from lab.experiments.common import ExperimentContext, Shipped, by_variant, pick, run_jobs
from lab.experiments.findings import Finding, below, ci_text, judge, kept, seed_values
from lab.experiments.plotting import grouped_bars, pyplot, save
from lab.experiments.stats import combine

# metric: (plot title, its name in a finding, unit)
METRICS = {
    "mean_tilt_deg": ("mean |tilt| (deg)", "mean |tilt|", "deg"),
    "mean_rollpitch_rate": ("mean roll/pitch rate (rad/s)", "roll/pitch rate", "rad/s"),
    "mean_vel_error": ("mean velocity error (m/s)", "velocity error", "m/s"),
}
LOGGED = (*METRICS, "falls_per_hour", "mean_base_drift_m", "ee_error_median_m", "wall_s")
STUDENTS = ("ours", "current_prediction", "instantaneous", "no_wrench")
WITH_WRENCH = ["ours", "current_prediction", "instantaneous"]
ARMS = ("light", "long", "heavy")


def soak_job(
    policy: str,
    arm: str,
    scene: str,
    minutes: float,
    reference: str,
    payload_kg: float,
    push_n: float = 0.0,
) -> dict:
    """One soak of shipped policy ``policy``: the figures of ``LOGGED``."""
    from lab.eval.soak import run_soak
    from lab.learning.manifest import available_policies

    pol = available_policies()[policy].load()
    res = run_soak(pol, arm, scene, minutes, reference, seed=0, progress=False,
                   payload_kg=payload_kg, push_n=push_n)  # fmt: skip
    return {k: float(getattr(res, k)) for k in LOGGED}


def _run(
    ctx: ExperimentContext,
    desc: str,
    policies: list[Shipped],
    settings: list[dict],
) -> list[dict]:
    """Every policy under every setting (``arm``, ``scene``, ``minutes``, ``reference``,
    ``payload_kg``, ``push_n``): one row each, with the setting and the policy's variant
    and seed."""
    jobs, rows = [], []
    for s in settings:
        for p in policies:
            setting = (s["arm"], s["scene"], s["minutes"], s["reference"])
            push = (s["push_n"],) if s.get("push_n") else ()  # a job without one keeps its key
            jobs.append((p.name, *setting, s.get("payload_kg", 0.0), *push))
            rows.append({"policy": p.name, "variant": p.variant, "seed": p.seed, **s})
    for row, res in zip(rows, run_jobs(soak_job, jobs, ctx, desc), strict=True):
        row.update(res)
    return rows


def _summary(rows: list[dict]) -> dict:
    return {k: by_variant(rows, k) for k in (*METRICS, "falls_per_hour")}


def _one_setting(ctx: ExperimentContext, name: str, pols: list[Shipped], setting: dict) -> dict:
    rows = _run(ctx, name, pols, [setting])
    return {"setting": setting, "rows": rows, "summary": _summary(rows)}


def ee_random(ctx: ExperimentContext) -> dict:
    pols = pick(ctx, ("ours", "no_wrench") if ctx.quick and not ctx.policies else STUDENTS)
    minutes = 2.0 if ctx.quick else 30.0
    setting = {"arm": "heavy", "scene": "rough", "minutes": minutes, "reference": "exp1"}
    return _one_setting(ctx, "ee_random", pols, setting)


def ee_sine(ctx: ExperimentContext) -> dict:
    pols = pick(ctx, STUDENTS)
    minutes = 0.5 if ctx.quick else 5.0
    setting = {"arm": "heavy", "scene": "flat", "minutes": minutes, "reference": "sine"}
    return _one_setting(ctx, "ee_sine", pols, setting)


def arm_configs(ctx: ExperimentContext) -> dict:
    pols = pick(ctx, ("ours", "no_wrench"))
    minutes = 1.0 / 3.0 if ctx.quick else 5.0
    settings = [{"arm": a, "scene": "flat", "minutes": minutes, "reference": "sine"} for a in ARMS]
    rows = _run(ctx, "arm_configs", pols, settings)
    summary = {a: _summary([r for r in rows if r["arm"] == a]) for a in ARMS}
    return {"settings": settings, "rows": rows, "summary": summary}


MISMATCH = ((1.0, 0.0), (3.0, 0.0), (1.0, 60.0), (3.0, 60.0))  # (payload kg, push N)


def mismatch_key(payload_kg: float, push_n: float) -> str:
    return f"{payload_kg:g} kg" + (f", {push_n:g} N pushes" if push_n else "")


def mismatch(ctx: ExperimentContext) -> dict:
    pols = pick(ctx, ("ours", "no_unobserved"))
    cases = MISMATCH[:1] if ctx.quick else MISMATCH
    settings = [
        {"arm": "heavy", "scene": "rough", "reference": "exp1", "payload_kg": kg, "push_n": f,
         "minutes": 1.0 if ctx.quick else (30.0 if (kg, f) == MISMATCH[0] else 10.0)}
        for kg, f in cases
    ]  # fmt: skip
    rows = _run(ctx, "mismatch", pols, settings)
    summary = _summary([r for r in rows if (r["payload_kg"], r["push_n"]) == MISMATCH[0]])
    by_case = {
        mismatch_key(kg, f): _summary(
            [r for r in rows if (r["payload_kg"], r["push_n"]) == (kg, f)]
        )
        for kg, f in cases
    }
    return {"settings": settings, "rows": rows, "summary": summary, "cases": by_case}


def plot_bars(groups: dict[str, dict], title: str, out: Path) -> None:
    """One panel per metric: a bar per variant (mean over seeds, whiskers min-max), side
    by side per group of ``groups`` ({group label: summary}; one group: no label)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(METRICS), figsize=(3.6 * len(METRICS), 3.2))
    for ax, (key, (label, _, _)) in zip(axes, METRICS.items(), strict=True):
        variants = list(next(iter(groups.values()))[key])
        grouped_bars(ax, {g: summary[key] for g, summary in groups.items()}, variants)
        ax.set_xticks(range(len(groups)), list(groups) if len(groups) > 1 else [""])
        ax.set_title(label, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=11)
    save(fig, out)


def _below(summary: dict, low: list[str], high: str, key: str, claim: str) -> Finding | None:
    """``findings.below`` of metric ``key``, named and in the unit of ``METRICS``."""
    _, label, unit = METRICS[key]
    return below(summary, low, high, key, label, unit, claim)


def ee_random_findings(res: dict) -> list[Finding]:
    s = res["summary"]
    return kept(
        _below(s, WITH_WRENCH, "no_wrench", key, claim)
        for key, claim in (
            (
                "mean_tilt_deg",
                "Exp. 1: the policies that observe the wrench tilt less than no_wrench",
            ),
            ("mean_rollpitch_rate", "Exp. 1: ... and rock less in roll and pitch"),
            (
                "mean_vel_error",
                "Exp. 1: no_wrench tracks the base velocity worse (it walks more tilted)",
            ),
        )
    )


def ee_sine_findings(res: dict) -> list[Finding]:
    s = res["summary"]
    out = kept(
        _below(
            s,
            [v],
            "instantaneous",
            key,
            f"Exp. 2: {v} (a prediction of the wrench ahead) {what} than instantaneous",
        )
        for v in ("ours", "current_prediction")
        for key, what in (("mean_tilt_deg", "tilts less"), ("mean_rollpitch_rate", "rocks less"))
    )
    out += kept(
        _below(
            s, WITH_WRENCH, "no_wrench", key, f"Exp. 2: the policies that observe the wrench {what}"
        )
        for key, what in (
            ("mean_tilt_deg", "tilt less than no_wrench"),
            ("mean_rollpitch_rate", "rock less in roll and pitch than no_wrench"),
        )
    )
    return out


def arm_configs_findings(res: dict) -> list[Finding]:
    s = res["summary"]
    out = kept(
        below(
            s[a],
            ["ours"],
            "no_wrench",
            "mean_tilt_deg",
            f"mean |tilt|, {a} arm",
            "deg",
            f"Exp. 2, {a} arm: ours tilts less than no_wrench",
        )
        for a in ARMS
        if a in s
    )
    tilt = {a: s[a]["mean_tilt_deg"] for a in ("light", "heavy") if a in s}
    if len(tilt) < 2 or not all(v in t for t in tilt.values() for v in ("ours", "no_wrench")):
        return out
    rise = {
        v: s["heavy"]["mean_tilt_deg"][v]["mean"] - s["light"]["mean_tilt_deg"][v]["mean"]
        for v in ("ours", "no_wrench")
    }
    vals = {(a, v): seed_values(s[a]["mean_tilt_deg"][v]) for a in ("light", "heavy")
            for v in ("ours", "no_wrench")}  # fmt: skip
    iv = None
    if all(x is not None for x in vals.values()):
        sign = {("heavy", "no_wrench"): 1.0, ("light", "no_wrench"): -1.0,
                ("heavy", "ours"): -1.0, ("light", "ours"): 1.0}  # fmt: skip
        iv = combine([(sign[k], x) for k, x in vals.items() if x is not None])
    out.append(
        Finding(
            "from the light to the heavy arm, ours' tilt rises less than no_wrench's",
            "",
            f"rise ours {rise['ours']:+.2f} deg, no_wrench {rise['no_wrench']:+.2f} deg",
            judge([iv], [rise["ours"] < rise["no_wrench"]]),
            None,
            ci_text(iv, "deg", "rise no_wrench - ours"),
        )
    )
    return out


def mismatch_findings(res: dict) -> list[Finding]:
    cases = res.get("cases") or {mismatch_key(*MISMATCH[0]): res["summary"]}
    return kept(
        _below(
            s,
            ["ours"],
            "no_unobserved",
            key,
            f"{case} unknown payload: ours lower {label} than no_unobserved",
        )
        for case, s in cases.items()
        for key, (_, label, _) in METRICS.items()
    )
