"""Manipulation tasks (our extension beyond the paper): does a prediction that knows the
contact help the base carry what the arm does?

Every run is the task's scripted demo (``lab.tasks.demo``) in the deployed loop, heavy
arm, flat ground, for ``ours``, ``instantaneous`` and ``no_wrench``, each with the
paper's wrench prediction and with the interaction-aware one (``AlmaSim.interaction_aware``:
the held contact's wrench added at every horizon). A start is randomised by walking the
robot for 1.5 s on a command drawn uniformly from the start's seed within
``START_COMMAND`` and letting it settle 1.5 s. Figures, per policy and setting, the mean
over ``STARTS`` starts:

- door: the fraction opened to 60 degrees, and the time it took (of those opened);
- cart: the largest mass (10 kg steps, 10-80 kg) pulled 3 m without a fall;
- carry: the fraction put on the goal table, the end-effector's mean error and the base's
  mean tilt while the box is held, at 0, 2.5 and 5 kg, its mass unknown to the arm; and
  the fraction put on the goal table at 2.5 and 5 kg with its mass known to the arm
  controller, the MPC's torque bound and the wrench prediction (``AlmaSim.payload_known``).

``--quick``: ``ours`` alone, one start, the door, the 30 kg cart and the 2.5 kg box.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lab.experiments.common import ExperimentContext, by_variant, pick, run_jobs
from lab.experiments.findings import Finding, ci_text, exceeds, judge
from lab.experiments.plotting import grouped_bars, pyplot, save

VARIANTS = ("ours", "instantaneous", "no_wrench")
STARTS = 3
CART_MASSES = tuple(float(m) for m in range(10, 81, 10))
BOX_MASSES = (0.0, 2.5, 5.0)
START_COMMAND = (0.05, 0.05, 0.1)  # the start walk's largest v_x, v_y (m/s) and w_z (rad/s)


def _sim(policy: str, task, aware: bool, start: int):
    """A sim with ``policy`` and ``task``, walked to a random start (module docstring)."""
    from lab.deploy.sim import AlmaSim

    sim = AlmaSim("heavy", "flat", policy=policy)
    sim.set_task(task)
    sim.interaction_aware = aware
    rng = np.random.default_rng([start, 7])
    v = rng.uniform(-1.0, 1.0, 3) * np.array(START_COMMAND)
    sim.set_manual_command(v)
    sim.step(300)
    sim.set_manual_command(None)
    sim.step(300)
    return sim


def task_job(policy: str, task: str, aware: bool, start: int, mass_kg: float,
             known: bool = False) -> dict:  # fmt: skip
    """One demo of shipped ``policy`` on ``task`` (``mass_kg``: the cart's or the box's;
    ``known``: the carried box's mass in the arm controller, the MPC and the wrench
    prediction, ``AlmaSim.payload_known``)."""
    from lab.tasks import TaskSpec
    from lab.tasks.demo import run_demo

    kw = {"cart": {"cart_mass_kg": mass_kg}, "carry": {"box_mass_kg": mass_kg}}.get(task, {})
    sim = _sim(policy, TaskSpec(task, **kw), aware, start)
    sim.payload_known = known
    errs, tilts = [], []

    def held(s) -> None:
        if s.task.grasp.held is not None:
            errs.append(float(np.linalg.norm(s.ee_w - s.target_w)))
            tilts.append(float(s.tilt_deg))

    try:
        r = run_demo(sim, held)
    finally:
        sim.close()
    return {"done": bool(r.done and r.falls == 0), "seconds": r.seconds, "falls": r.falls,
            "ee_err_m": float(np.mean(errs)) if errs else float("nan"),
            "tilt_deg": float(np.mean(tilts)) if tilts else float("nan")}  # fmt: skip


def run(ctx: ExperimentContext) -> dict:
    pols = pick(ctx, ("ours",) if ctx.quick and not ctx.policies else VARIANTS)
    starts = range(1 if ctx.quick else STARTS)
    carts = (30.0,) if ctx.quick else CART_MASSES
    boxes = (2.5,) if ctx.quick else BOX_MASSES
    cases = [("door", 0.0, ()), *(("carry", m, ()) for m in boxes),
             *(("carry", m, (True,)) for m in boxes if m > 0)]  # fmt: skip
    jobs = [(p.name, t, a, s, m, *k) for p in pols for a in (False, True) for s in starts
            for t, m, k in cases]  # fmt: skip
    keys = ("policy", "task", "aware", "start", "mass_kg", "known")
    rows = [dict(zip(keys, (*j, False)[:6], strict=True)) | r
            for j, r in zip(jobs, run_jobs(task_job, jobs, ctx, "tasks"), strict=True)]  # fmt: skip
    cart_rows = [{"policy": p.name, "aware": a, "start": s, "cart_kg": 0.0}
                 for p in pols for a in (False, True) for s in starts]  # fmt: skip
    climbing = list(cart_rows)  # each ladder stops at its first mass not pulled 3 m
    for m in carts:  # one rung of every ladder still climbing at a time, in parallel
        if not climbing:
            break
        ran = run_jobs(task_job, [(r["policy"], "cart", r["aware"], r["start"], m)
                                  for r in climbing], ctx, "tasks")  # fmt: skip
        climbing = [r for r, out in zip(climbing, ran, strict=True) if out["done"]]
        for r in climbing:
            r["cart_kg"] = m
    of = {p.name: p for p in pols}
    for r in rows + cart_rows:
        r["variant"], r["seed"] = of[r["policy"]].variant, of[r["policy"]].seed
    return {"rows": rows, "cart_rows": cart_rows, "summary": _summary(rows, cart_rows)}


def _per_seed(rows: list[dict], key: str) -> list[dict]:
    """Each (policy, setting)'s mean of ``key`` over its starts: one row per seed."""
    groups: dict[tuple, list[float]] = {}
    for r in rows:
        groups.setdefault((r["policy"], r["variant"], r["aware"]), []).append(float(r[key]))
    return [{"variant": v, "aware": a, key: float(np.nanmean(x)) if np.isfinite(x).any()
             else float("nan")} for (_, v, a), x in groups.items()]  # fmt: skip


def _summary(rows: list[dict], cart_rows: list[dict]) -> dict:
    out: dict = {}
    for label, sel, key in (
        ("door done", lambda r: r["task"] == "door", "done"),
        ("carry done", lambda r: r["task"] == "carry" and not r["known"], "done"),
        ("carry EE error (m)", lambda r: r["task"] == "carry" and not r["known"], "ee_err_m"),
        ("carry tilt (deg)", lambda r: r["task"] == "carry" and not r["known"], "tilt_deg"),
        ("carry done, payload known", lambda r: r["task"] == "carry" and r["known"], "done"),
    ):
        per = _per_seed([r for r in rows if sel(r)], key)
        out[label] = {f"aware={a}": by_variant([r for r in per if r["aware"] == a], key)
                      for a in (False, True)}  # fmt: skip
    per = _per_seed(cart_rows, "cart_kg")
    out["cart kg pulled 3 m"] = {
        f"aware={a}": by_variant([r for r in per if r["aware"] == a], "cart_kg")
        for a in (False, True)
    }
    return out


def findings(res: dict) -> list[Finding]:
    """Whether the interaction-aware prediction helps each variant, per figure."""
    out = []
    better = {"door done": 1.0, "carry done": 1.0, "cart kg pulled 3 m": 1.0,
              "carry EE error (m)": -1.0, "carry tilt (deg)": -1.0,
              "carry done, payload known": 1.0}  # fmt: skip
    for label, sign in better.items():
        s = res["summary"][label]
        on, off = s["aware=True"], s["aware=False"]
        for v in on:
            if v not in off:
                continue
            iv = exceeds(on[v], off[v]) if sign > 0 else exceeds(off[v], on[v])
            holds = sign * (on[v]["mean"] - off[v]["mean"]) > 0
            out.append(
                Finding(
                    f"{v}: the interaction-aware prediction improves {label}",
                    "(not in the paper)",
                    f"with {on[v]['mean']:.3g}, without {off[v]['mean']:.3g}",
                    judge([iv], [holds]),
                    None,
                    ci_text(iv, "", "gain"),
                )
            )
    return out


def plot(res: dict, out: Path) -> None:
    plt = pyplot()
    s = res["summary"]
    fig, axes = plt.subplots(1, len(s), figsize=(3.4 * len(s), 3.2))
    for ax, (label, groups) in zip(np.atleast_1d(axes), s.items(), strict=True):
        variants = list(next(iter(groups.values())))
        grouped_bars(ax, groups, variants)
        ax.set_xticks(range(len(groups)), ["paper's", "interaction-aware"], fontsize=8)
        ax.set_title(label, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    np.atleast_1d(axes)[0].legend(fontsize=8)
    save(fig, out)
