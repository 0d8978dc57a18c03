"""Benchmark: the server's memory while the app records (prints figures, asserts none).

    python -m lab.bench.recording [--minutes 60] [--policy teacher] [--arm heavy]

Runs the viewer (``LabViewer``, no browser connected) frame by frame as its loop does (sim
steps for 1/30 s, body poses and overlays streamed, plots every third frame, the
recorder's frame), unpaced, with a recording running from the start, for ``minutes`` of
simulated time, while the end-effector target moves to a new random reachable point every
5 s. It prints the process's resident memory (RSS, from ``/proc/self/status``) every
simulated minute, its growth from the first minute to the last, and the time to draw
``scene.viser`` after the stop (another process) with that process's peak resident
memory. A recording of a user session of ``minutes`` minutes writes the same frames.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro


def rss_mb() -> float:
    """Resident set size of this process (MB), ``VmRSS`` of ``/proc/self/status``."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return float(line.split()[1]) / 1024.0
    return float("nan")


@dataclass
class RecordingBenchArgs:
    """Measure the app's memory over a long recording."""

    minutes: float = 60.0  # simulated
    policy: str = "teacher"
    arm: str = "heavy"
    port: int = 8093
    out: Path | None = None  # recording directory (default: a temporary one)


def main() -> None:
    import torch

    from lab.app.viewer import LabViewer, ViewerConfig

    a = tyro.cli(RecordingBenchArgs)
    torch.set_num_threads(1)
    out = a.out or Path(tempfile.mkdtemp(prefix="alma_rec_bench_")) / "session"
    viewer = LabViewer(ViewerConfig(host="127.0.0.1", port=a.port, arm=a.arm, policy=a.policy))
    sim = viewer.sim
    rng = np.random.default_rng(0)
    home = sim.ee_w.copy()
    viewer._start_recording(out)
    frame_s = 1.0 / 30.0
    steps = round(frame_s / sim.model.opt.timestep)
    n_frames = round(60.0 * a.minutes / frame_s)
    per_min = round(60.0 / frame_s)
    rows: list[tuple[float, float, float]] = []
    t0 = time.perf_counter()
    print(f"recording {a.minutes:g} simulated minutes to {out} ({n_frames} frames)")
    for k in range(n_frames):
        if k % round(5.0 / frame_s) == 0:
            viewer._set_target(home + rng.uniform([-0.2, -0.4, -0.3], [0.4, 0.4, 0.3]))
        sim.step(steps)
        if sim.fallen:
            sim.reset()
        assert viewer.recorder is not None
        viewer.recorder.log()
        viewer._stream()
        if k % 3 == 0:
            viewer.plots.update(sim)
        if (k + 1) % per_min == 0:
            rows.append(((k + 1) / per_min, rss_mb(), time.perf_counter() - t0))
            m, r, w = rows[-1]
            print(f"  minute {m:5.1f}: RSS {r:7.1f} MB  (wall {w:6.0f} s)", flush=True)
    t_stop = time.perf_counter()
    viewer._stop_recording(wait=True)
    draw_s = time.perf_counter() - t_stop
    viewer.sim.close()
    viewer.server.stop()
    size = {p.name: p.stat().st_size / 1e6 for p in out.iterdir()}
    if rows:
        first, last = rows[0][1], rows[-1][1]
        print(f"RSS after minute 1: {first:.1f} MB, after minute {rows[-1][0]:g}: {last:.1f} MB, "
              f"growth {last - first:+.1f} MB")  # fmt: skip
    files = ", ".join(f"{n} {s:.1f}" for n, s in sorted(size.items()))
    import resource

    child_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    print(f"peak RSS of the scene-drawing process: {child_mb:.1f} MB")
    if (out / "scene.viser").is_file():
        print(f"scene.viser drawn in {draw_s:.0f} s (separate process); files (MB): {files}")
    else:
        print(
            f"scene.viser NOT written: its drawing process ended after {draw_s:.0f} s "
            f"without it (python app.py --replay {out} draws it again); files (MB): {files}"
        )


if __name__ == "__main__":
    main()
