"""``python -m lab``: the app (``lab.app.cli``), as ``alma-lab`` and ``python app.py``."""

from lab.app.cli import cli

if __name__ == "__main__":
    cli()
