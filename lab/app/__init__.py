"""The interactive lab's viser front end (``viewer``) and its pieces: drawing, plots, compare
mode, the browser helpers. The loop it shows is ``lab.deploy``; recordings are
``lab.recording``. ``app.py`` at the repo root only parses the CLI and calls
``viewer.run``."""
