"""The Record tab: start and stop a session recording, and say where it went.

A recording's signal log is written by ``lab.recording.recorder.Recorder`` while the sim
runs; when it stops, its ``scene.viser`` is drawn by a child process (a *scene job*). The
panel polls those jobs and reports each one's outcome, with the command that replays it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import viser

from lab.deploy.sim import AlmaSim
from lab.recording.recorder import Recorder


class RecordPanel:
    """The Record tab's widgets, the recording in progress and the scene jobs of the
    stopped ones."""

    def __init__(self, gui: viser.GuiApi, on_toggle) -> None:
        self.path = gui.add_text("path", "recordings/session")
        self.button = gui.add_button("Start recording")
        self.text = gui.add_markdown("not recording")
        self.recorder: Recorder | None = None
        self.scene_jobs: list = []  # (path, subprocess.Popen) of scene.viser builds
        self.button.on_click(lambda _: on_toggle())

    def start(self, path: Path, sim: AlmaSim, scales: tuple[float, float],
              twin: AlmaSim | None, twin_offset_w: np.ndarray) -> None:  # fmt: skip
        """Record ``sim`` (and the twin, drawn at ``twin_offset_w``) to ``path``."""
        self.recorder = Recorder(path, sim, *scales)
        if twin is not None:
            self.recorder.set_twin(twin, twin_offset_w)
        self.button.label = "Stop recording"
        self.text.content = f"recording to `{path}`"

    def stop(self, wait: bool = False) -> None:
        """Finish the signal log; its scene is drawn in another process (``wait``: until
        it is written, as on shutdown)."""
        if self.recorder is not None:
            path = self.recorder.path
            self.scene_jobs.append((path, self.recorder.close(wait=wait)))
            self.recorder = None
            self.button.label = "Start recording"
            self.text.content = f"saved `{path}`; drawing its scene ..."
        self.poll()

    def poll(self) -> None:
        """Report the scene jobs that have finished."""
        for path, job in list(self.scene_jobs):
            if job.poll() is None:
                continue
            self.scene_jobs.remove((path, job))
            if job.returncode == 0:
                self.text.content = f"saved `{path}` (replay: `python app.py --replay {path}`)"
            else:
                log = Path(path) / "scene.log"
                err = (log.read_text() if log.is_file() else "").strip().splitlines()
                self.text.content = (
                    f"saved `{path}/signals.mcap`; drawing scene.viser failed "
                    f"({err[-1] if err else job.returncode}); `--replay` draws it again"
                )

    def wait(self) -> None:
        """Wait for every scene job (shutdown)."""
        for _, job in self.scene_jobs:
            job.wait()
