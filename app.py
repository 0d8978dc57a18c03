"""ALMA Lab: ``python app.py`` serves ALMA live in MuJoCo at http://localhost:8080."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import tyro


@dataclass
class AppConfig:
    """Run the interactive lab."""

    host: str = "0.0.0.0"
    port: int = 8080
    arm: str = "heavy"  # light | heavy | long | wrist | brick
    scene: str = "flat"  # a scene file in scenes/ (flat, rough, steps, stairs, curriculum)
    primitives: bool = False  # draw primitive shapes instead of ANYmal's meshes
    # a policy name from the Policy panel; "" starts the manifest's first (the paper's
    # student, "ours"), "stand" the joint PD without a policy
    policy: str = ""
    record: Path | None = None  # record the session into this directory from the start
    # solve the arm MPC in its own thread beside the loop (plans then start one MPC period,
    # 10 ms, after the state they were planned from); --no-mpc-thread: the experiments' loop
    mpc_thread: bool = True
    # where that solve runs: a "thread", or a "process" with its own interpreter (the
    # tick's Python then does not contend with the loop's for the GIL; the same plans to
    # the bit)
    mpc_worker: Literal["thread", "process"] = "thread"
    replay: Path | None = None  # serve a recording directory for playback instead
    # compare mode: a second robot with this policy (e.g. no_wrench) beside the first,
    # under the same drags, pushes, payload and occlusion; "" off
    compare: str = ""


def main(cfg: AppConfig) -> None:
    if not 1 <= cfg.port <= 65535:
        raise SystemExit(f"--port must be in 1..65535, got {cfg.port}")
    try:
        if cfg.replay is not None:
            from lab.recording.replay import replay

            replay(cfg.replay, cfg.host, cfg.port)
            return
        from lab.app.viewer import ViewerConfig, run
        from lab.learning.manifest import default_policy

        policy = {"": default_policy(), "stand": None}.get(cfg.policy, cfg.policy)
        run(
            ViewerConfig(
                cfg.host,
                cfg.port,
                cfg.arm,
                cfg.scene,
                use_meshes=not cfg.primitives,
                policy=policy,
                record=cfg.record,
                mpc_thread=cfg.mpc_thread,
                mpc_worker=cfg.mpc_worker,
                compare=cfg.compare or None,
            )
        )
    except ValueError as e:  # bad --arm / --scene: say what is allowed
        raise SystemExit(f"error: {e}") from None
    except KeyboardInterrupt:  # Ctrl-C while still starting up
        raise SystemExit(130) from None


if __name__ == "__main__":
    main(tyro.cli(AppConfig))
