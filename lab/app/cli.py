"""The app's command line: ``alma-lab``, ``python -m lab`` or ``python app.py`` serve ALMA
live in MuJoCo at http://localhost:8080 (``--replay PATH`` plays a recording back)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import tyro

from lab.app.viewer import ViewerConfig


@dataclass
class AppConfig(ViewerConfig):
    """Run the interactive lab, or play a recording back."""

    replay: Path | None = None  # serve a recording directory for playback instead


def main(cfg: AppConfig) -> None:
    """Serve the lab (or ``cfg.replay``) until Ctrl-C; a bad flag exits with its reason."""
    if not 1 <= cfg.port <= 65535:
        raise SystemExit(f"--port must be in 1..65535, got {cfg.port}")
    try:
        if cfg.replay is not None:
            from lab.recording.replay import replay

            replay(cfg.replay, cfg.host, cfg.port)
            return
        from lab.app.viewer import run

        run(cfg)
    except ValueError as e:  # bad --arm / --scene: say what is allowed
        raise SystemExit(f"error: {e}") from None
    except KeyboardInterrupt:  # Ctrl-C while still starting up
        raise SystemExit(130) from None


def cli() -> None:
    """The ``alma-lab`` console script."""
    main(tyro.cli(AppConfig, prog="alma-lab"))
