"""The Record tab: start and stop a session recording, say where it went, and export the
last one as an MP4 clip or a Foxglove file.

A recording's signal log is written by ``lab.recording.recorder.Recorder`` while the sim
runs; when it stops, its ``scene.viser`` is drawn by a child process (a *scene job*). The
exports run as child processes too (``python -m lab.video``, ``python -m
lab.recording.foxglove``), so the sim never waits on them. The panel polls those jobs and
reports each one's outcome: the command that replays it, or the file written, or the
last line of the job's log when it failed.
"""

from __future__ import annotations

import subprocess
import sys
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
        self.video = gui.add_button("Export MP4 of the last recording", disabled=True)
        self.foxglove = gui.add_button("Export for Foxglove", disabled=True)
        self.recorder: Recorder | None = None
        self.last: Path | None = None  # the last recording stopped
        self.scene_jobs: list = []  # (path, subprocess.Popen, what) of child jobs
        self.button.on_click(lambda _: on_toggle())
        self.video.on_click(lambda _: self._export("video"))
        self.foxglove.on_click(lambda _: self._export("foxglove"))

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
            self.scene_jobs.append((path, self.recorder.close(wait=wait), "scene"))
            self.recorder = None
            self.last = path
            self.video.disabled = self.foxglove.disabled = False
            self.button.label = "Start recording"
            self.text.content = f"saved `{path}`; drawing its scene ..."
        self.poll()

    def _export(self, what: str) -> None:
        self.export(what)

    def export(self, what: str) -> subprocess.Popen | None:
        """Start exporting the last recording (``"video"``: ``clip.mp4``, ``"foxglove"``:
        ``foxglove.mcap``, both in the recording's directory) in a child process whose
        messages go to ``video.log`` / ``foxglove.log`` there; None when there is none yet
        or one of the same kind still runs."""
        if self.last is None:
            self.text.content = "record a session first: the exports take the last one"
            return None
        if any(w == what and p == self.last for p, _, w in self.scene_jobs):
            self.text.content = f"the {what} export of `{self.last}` is still running"
            return None
        module = "lab.video" if what == "video" else "lab.recording.foxglove"
        cmd = [sys.executable, "-m", module, str(self.last)]
        if what == "video":
            cmd += ["--out", str(self.last / "clip.mp4")]
        with open(self.last / f"{what}.log", "w") as log:
            job = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        self.scene_jobs.append((self.last, job, what))
        self.text.content = f"exporting `{self.last}` ({what}) ..."
        return job

    def poll(self) -> None:
        """Report the jobs that have finished."""
        done = {
            "scene": lambda p: f"saved `{p}` (replay: `python app.py --replay {p}`)",
            "video": lambda p: f"wrote `{p}/clip.mp4`",
            "foxglove": lambda p: f"wrote `{p}/foxglove.mcap` (open it in Foxglove)",
        }
        for path, job, what in list(self.scene_jobs):
            if job.poll() is None:
                continue
            self.scene_jobs.remove((path, job, what))
            if job.returncode == 0:
                self.text.content = done[what](path)
                continue
            log = Path(path) / f"{what}.log"
            err = (log.read_text() if log.is_file() else "").strip().splitlines()
            why = err[-1] if err else job.returncode
            if what == "scene":
                self.text.content = (f"saved `{path}/signals.mcap`; drawing scene.viser failed "
                                     f"({why}); `--replay` draws it again")  # fmt: skip
            else:
                self.text.content = f"the {what} export of `{path}` failed ({why})"

    def wait(self) -> None:
        """Wait for the scene jobs (shutdown); an export carries on by itself."""
        for _, job, what in self.scene_jobs:
            if what == "scene":
                job.wait()
