"""The paper's experiments (Sec. IV), each one command, each writing ``results/NAME/``.

    python -m lab.experiments NAME [--quick] [--seeds 0 1] [--policies ours no_wrench]
    python -m lab.experiments all [--quick]

``EXPERIMENTS`` maps each name to its ``Experiment``: the function that runs it, the one
that plots it, and the one that sets its figures against the paper's claims
(``lab.experiments.findings``). Every run regenerates ``results/REPORT.md`` from the
``result.json`` files there (``lab.experiments.report``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from lab.experiments import curves, decoded, disturbance, occlusion, push, tasks, tracking
from lab.experiments.common import ExperimentContext
from lab.experiments.findings import Finding


@dataclass(frozen=True)
class Experiment:
    name: str
    title: str  # the paper's section / figure
    run: Callable[[ExperimentContext], dict]
    plot: Callable[[dict, Path], None]
    findings: Callable[[dict], list[Finding]]


def _bars(title: str) -> Callable[[dict, Path], None]:
    return lambda res, out: tracking.plot_bars({"": res["summary"]}, title, out)


def _mismatch_bars(res: dict, out: Path) -> None:
    groups = res.get("cases") or {"1 kg": res["summary"]}
    tracking.plot_bars(groups, "Experiment 1 with an unknown payload", out)


def _arm_bars(res: dict, out: Path) -> None:
    tracking.plot_bars(res["summary"], "Exp. 2 per arm configuration", out)


EXPERIMENTS: dict[str, Experiment] = {
    e.name: e
    for e in (
        Experiment(
            "teacher_curves",
            "Teacher training with / without o_w (Fig. 8)",
            curves.run,
            curves.plot,
            curves.findings,
        ),
        Experiment(
            "ee_random",
            "Experiment 1, random EE targets (Fig. 9a)",
            tracking.ee_random,
            _bars("Experiment 1: random targets, rough, heavy arm"),
            tracking.ee_random_findings,
        ),
        Experiment(
            "ee_sine",
            "Experiment 2, EE swinging side to side (Fig. 9b)",
            tracking.ee_sine,
            _bars("Experiment 2: sine target, heavy arm"),
            tracking.ee_sine_findings,
        ),
        Experiment(
            "arm_configs",
            "Arm configurations, zero-shot (Fig. 10)",
            tracking.arm_configs,
            _arm_bars,
            tracking.arm_configs_findings,
        ),
        Experiment("push", "Announced push (Sec. IV-E)", push.run, push.plot, push.findings),
        Experiment(
            "mismatch",
            "Dynamics mismatch, unknown payload, 1 kg and 3 kg, with and without pushes "
            "(Sec. IV-G, Fig. 11)",
            tracking.mismatch,
            _mismatch_bars,
            tracking.mismatch_findings,
        ),
        Experiment(
            "occlusion",
            "Dependency on the wrench observation (Fig. 12)",
            occlusion.run,
            occlusion.plot,
            occlusion.findings,
        ),
        Experiment(
            "decoded",
            "Explicit wrench compensation (Table I)",
            decoded.run,
            decoded.plot,
            decoded.findings,
        ),
        Experiment(
            "tasks",
            "Manipulation tasks with the interaction-aware prediction (our extension)",
            tasks.run,
            tasks.plot,
            tasks.findings,
        ),
        Experiment(
            "ee_disturbance",
            "EE tracking under base disturbance (Sec. IV-D)",
            disturbance.run,
            disturbance.plot,
            disturbance.findings,
        ),
    )
}

__all__ = ["EXPERIMENTS", "Experiment", "ExperimentContext", "Finding"]
