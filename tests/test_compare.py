"""Compare mode's pieces that need no browser: the twin's target, the panel's table, and
the viewer's lockstep of two robots under one push."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from lab.app.compare import CompareRow, compare_table, twin_target
from lab.robot.spatial import rpy_to_matrix


class _Base:
    def __init__(self, p, yaw):
        self.p, self.R = np.asarray(p, float), rpy_to_matrix((0.0, 0.0, float(yaw)))

    def base_frame(self):
        return self.p, self.R


def test_the_twin_target_keeps_the_offset_from_its_base():
    """A target 0.5 m ahead of the first robot (facing +x) is 0.5 m ahead of a twin facing
    +y, from the twin's own base."""
    a, b = _Base([1.0, 2.0, 0.5], 0.0), _Base([-3.0, 0.0, 0.55], math.pi / 2)
    p = twin_target(a, b, np.array([1.5, 2.0, 0.9]))  # type: ignore[arg-type]
    np.testing.assert_allclose(p, [-3.0, 0.5, 0.95], atol=1e-12)


def test_the_table_has_one_column_per_robot():
    rows = [CompareRow("A", "ours", 0, 2.5, 1.3, 101.0, 111.0),
            CompareRow("B", "no_wrench", 1, 4.0, 2.0, 99.0, 120.0)]  # fmt: skip
    md = compare_table(rows)
    lines = md.splitlines()
    assert lines[0] == "| | **A** | **B** |"
    assert "| policy | ours | no_wrench |" in lines
    assert "| falls | 0 | 1 |" in lines
    assert "| EE error | 1.3 cm | 2.0 cm |" in lines
    assert all(line.count("|") == 4 for line in lines)  # no cell breaks the columns


@pytest.mark.slow
def test_the_viewer_steps_two_robots_in_lockstep_under_one_push():
    """``LabViewer`` with ``compare``: both robots advance together, a push acts on both
    with the same base-frame force, a target drag moves both targets by the same offset
    from each base, and the plots hold the twin's columns."""
    from lab.app.viewer import LabViewer, ViewerConfig
    from lab.recording.reconstruct import free_port

    v = LabViewer(ViewerConfig(host="127.0.0.1", port=free_port(), policy="stand", compare="stand"))
    try:
        twin = v.twin
        assert twin is not None and len(v.sims()) == 2
        for _ in range(20):
            for sim in v.sims():
                sim.step(7)
            v._stream()
            v.plots.update(v.sim, v.twin)
        assert twin.time == pytest.approx(v.sim.time)
        v._push()
        pushes = [(sim.base_frame()[1], sim.push) for sim in v.sims()]
        f = [R.T @ push.force_world for R, push in pushes if push is not None]
        assert len(f) == 2
        np.testing.assert_allclose(f[0], f[1], atol=1e-9)
        p = v.sim.ee_w + np.array([0.05, 0.1, 0.0])
        v._set_target(p)
        b1, R1 = v.sim.base_frame()
        b2, R2 = twin.base_frame()
        np.testing.assert_allclose(R1.T @ (v.sim.target_asked_w - b1),
                                   R2.T @ (twin.target_asked_w - b2), atol=1e-9)  # fmt: skip
        assert np.isfinite(v.plots.shown()[:, 24:]).all()
        v._stop_twin()
        assert v.twin is None and len(v.sims()) == 1
    finally:
        for sim in v.sims():
            sim.close()
        v.server.stop()


@pytest.mark.slow
def test_a_recording_holds_both_robots_and_draws_the_second_aside(tmp_path):
    """A recording made in compare mode holds the second robot's channels under
    ``/twin`` (one message per frame each), ``meta.json`` names its policy and offset,
    and the scene drawn from it moves the twin's bodies 3 m aside of where it simulated,
    with its own wrench arrows."""
    from lab.app.compare import OFFSET_W
    from lab.deploy.sim import AlmaSim
    from lab.recording.reconstruct import frames_of
    from lab.recording.recorder import Recorder
    from lab.recording.scene_file import read_viser
    from lab.recording.signals import ROBOT_TOPICS, TWIN_PREFIX, read_signals

    sim, twin = AlmaSim("heavy", "flat"), AlmaSim("heavy", "flat")
    rec = Recorder(tmp_path / "rec", sim)
    rec.set_twin(twin, OFFSET_W)
    bases = []
    for _ in range(8):
        for s in (sim, twin):
            s.step(7)
        rec.log()
        bases.append(twin.base_frame()[0].copy())
    assert rec.close(wait=True).returncode == 0
    counts: dict[str, int] = {}
    for topic, _ in read_signals(tmp_path / "rec" / "signals.mcap"):
        counts[topic] = counts.get(topic, 0) + 1
    assert all(counts[TWIN_PREFIX + t] == 8 for t in ROBOT_TOPICS), counts
    meta = json.loads((tmp_path / "rec" / "meta.json").read_text())
    assert meta["twin"] == {"policy": AlmaSim.STAND, "offset_w": [0.0, 3.0, 0.0]}
    frames = list(frames_of(tmp_path / "rec" / "signals.mcap"))
    assert len(frames) == 8 and all(f.twin is not None for f in frames)
    msgs = [m for _, m in read_viser(tmp_path / "rec" / "scene.viser")["messages"]]
    base = [m["position"] for m in msgs
            if m["type"] == "SetPositionMessage" and m["name"] == "/twin/robot/base"]  # fmt: skip
    assert len(base) >= 2
    np.testing.assert_allclose(base[-1], bases[-1] + OFFSET_W, atol=1e-6)
    assert sum(m["type"] == "ArrowMessage" and m["name"] == "/twin/wrench" for m in msgs) == 8
