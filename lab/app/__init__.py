"""The interactive lab: a headless ALMA simulation (``sim``) and its viser front end
(``viewer``). ``app.py`` at the repo root only parses the CLI and calls ``viewer.run``."""
