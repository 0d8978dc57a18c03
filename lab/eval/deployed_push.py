"""The announced push in the deployed loop: ``AlmaSim`` with an arm, the MPC and its wrench
prediction running, the robot standing and holding the end-effector where it settled.

    python -m lab.eval.deployed_push --policy ours --directions side front

For each force of an ascending ladder (``step_n`` N apart, up to ``max_n``), from a reset:
the robot stands ``SETTLE_S``; a step force ``F u`` (``u`` horizontal, turned from the
base's heading at the push's announcement) acts on the base for ``DURATION_S`` from
``ANNOUNCE_S`` after the announcement, and the wrench observation shows it ``ANNOUNCE_S``
ahead (its horizons reach 0.8 s, so the whole push shows before it starts). The force is
withstood when the robot does not fall and its base moves less than ``MAX_DEVIATION_M``
along ``u`` from where it stood at the announcement, until ``AFTER_S`` after the push.
The figure is the largest force below which every force of the ladder is withstood; the
ladder stops at the first force that is not.

Directions (where the push comes from, in the base's heading frame, x forward, y left):
``side`` pushes towards +y (the paper's lateral push), ``front`` towards -x, ``behind``
towards +x, ``front_left`` towards (-x - y) / sqrt 2 and ``front_right`` towards
(-x + y) / sqrt 2.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from lab.deploy.sim import AlmaSim
from lab.learning.policy import LoadedPolicy

SETTLE_S = 3.0  # s standing before the announcement
ANNOUNCE_S = 1.0  # s between the announcement and the push
DURATION_S = 1.0  # s the push acts
AFTER_S = 1.5  # s watched after it ends
MAX_DEVIATION_M = 0.15
PUSH_FROM = {
    "side": (0.0, 1.0),
    "front": (-1.0, 0.0),
    "behind": (1.0, 0.0),
    "front_left": (-math.sqrt(0.5), -math.sqrt(0.5)),
    "front_right": (-math.sqrt(0.5), math.sqrt(0.5)),
}  # direction: the force's unit vector in the heading frame


@dataclass
class PushTrial:
    force_n: float
    fell: bool
    deviation_m: float  # the largest base motion along the push

    @property
    def withstood(self) -> bool:
        return not self.fell and self.deviation_m < MAX_DEVIATION_M


@dataclass
class DeployedPush:
    """One direction's ladder: the trials run and the largest force withstood."""

    direction: str
    trials: list[PushTrial] = field(default_factory=list)

    @property
    def withstood_n(self) -> float:
        best = 0.0
        for t in self.trials:
            if not t.withstood:
                break
            best = t.force_n
        return best


def push_trial(sim: AlmaSim, direction: str, force_n: float) -> PushTrial:
    """One push of ``force_n`` N from ``direction`` on ``sim`` after a reset (module doc)."""
    sim.reset()
    dt = sim.model.opt.timestep
    sim.step(round(SETTLE_S / dt))
    p0, R = sim.base_frame()
    yaw = math.atan2(R[1, 0], R[0, 0])
    ux, uy = PUSH_FROM[direction]
    u = np.array(
        [math.cos(yaw) * ux - math.sin(yaw) * uy, math.sin(yaw) * ux + math.cos(yaw) * uy, 0.0]
    )
    sim.start_push(force_n * u, DURATION_S, announce_s=ANNOUNCE_S, delay_s=ANNOUNCE_S)
    falls0, dev = len(sim.falls), 0.0
    every = sim.mpc_every
    for _ in range(round((ANNOUNCE_S + DURATION_S + AFTER_S) / (dt * every))):
        sim.step(every)
        dev = max(dev, float(abs((sim.base_frame()[0] - p0) @ u)))
        if len(sim.falls) > falls0:
            return PushTrial(force_n, True, dev)
    return PushTrial(force_n, False, dev)


def deployed_push(
    policy: str | LoadedPolicy,
    directions: tuple[str, ...] = tuple(PUSH_FROM),
    arm: str = "heavy",
    step_n: float = 10.0,
    max_n: float = 400.0,
) -> list[DeployedPush]:
    """The ladder of each direction (module docstring) for ``policy`` (a Policy panel name
    or a loaded policy) carrying ``arm``."""
    from lab.eval.soak import _deploy

    bad = [d for d in directions if d not in PUSH_FROM]
    if bad:
        raise ValueError(f"unknown push directions {bad}; valid: {list(PUSH_FROM)}")
    if not (0.0 < step_n <= max_n <= 1000.0):
        raise ValueError(f"need 0 < step_n <= max_n <= 1000 N, got {step_n}, {max_n}")
    sim = AlmaSim(arm=arm, scene="flat")
    try:
        _deploy(sim, policy)
        out = []
        for d in directions:
            res = DeployedPush(d)
            for f in np.arange(step_n, max_n + 1e-9, step_n):
                trial = push_trial(sim, d, float(f))
                res.trials.append(trial)
                if not trial.withstood:
                    break
            out.append(res)
        return out
    finally:
        sim.close()


@dataclass
class DeployedPushArgs:
    """The largest announced push withstood in the deployed loop, per direction."""

    policy: str = "ours"  # a Policy panel name
    directions: tuple[str, ...] = tuple(PUSH_FROM)
    arm: str = "heavy"
    step_n: float = 10.0
    max_n: float = 400.0


def main() -> None:
    import torch
    import tyro

    args = tyro.cli(DeployedPushArgs)
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    try:
        found = deployed_push(args.policy, args.directions, args.arm, args.step_n, args.max_n)
    except ValueError as e:
        raise SystemExit(str(e)) from None
    for r in found:
        last = r.trials[-1]
        why = "fell" if last.fell else f"moved {last.deviation_m:.2f} m"
        end = "" if last.withstood else f"; at {last.force_n:.0f} N it {why}"
        print(f"{args.policy} / {args.arm}, pushed {r.direction}: {r.withstood_n:.0f} N{end}")
    print(f"({time.perf_counter() - t0:.0f} s wall)")


if __name__ == "__main__":
    main()
