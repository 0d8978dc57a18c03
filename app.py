"""ALMA Lab: ``python app.py`` serves ALMA live in MuJoCo at http://localhost:8080 (the
same command as ``alma-lab`` and ``python -m lab``: ``lab.app.cli``)."""

from lab.app.cli import AppConfig, cli, main

__all__ = ["AppConfig", "main"]

if __name__ == "__main__":
    cli()
