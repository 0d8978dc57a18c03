"""ALMA Lab: ``python app.py`` serves ALMA live in MuJoCo at http://localhost:8080."""

from __future__ import annotations

from dataclasses import dataclass

import tyro


@dataclass
class AppConfig:
    """Run the interactive lab."""

    host: str = "0.0.0.0"
    port: int = 8080
    arm: str = "heavy"  # light | heavy | long | wrist | brick
    scene: str = "flat"  # a scene file in scenes/ (flat, rough, steps, stairs, curriculum)
    primitives: bool = False  # draw primitive shapes instead of ANYmal's meshes
    policy: str | None = None  # a policy name from the Policy panel (default: stand)


def main(cfg: AppConfig) -> None:
    from lab.app.viewer import ViewerConfig, run

    if not 1 <= cfg.port <= 65535:
        raise SystemExit(f"--port must be in 1..65535, got {cfg.port}")
    try:
        run(
            ViewerConfig(
                cfg.host,
                cfg.port,
                cfg.arm,
                cfg.scene,
                use_meshes=not cfg.primitives,
                policy=cfg.policy,
            )
        )
    except ValueError as e:  # bad --arm / --scene: say what is allowed
        raise SystemExit(f"error: {e}") from None


if __name__ == "__main__":
    main(tyro.cli(AppConfig))
