"""Recordings in Foxglove: typed signal schemas, wall-clock log times, and the export's
frame transforms and scene entities read back with the standard ``mcap`` reader."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """A 12-frame session with an arm change at frame 6."""
    import torch

    from lab.deploy.sim import AlmaSim
    from lab.recording.recorder import Recorder

    torch.set_num_threads(1)
    path = tmp_path_factory.mktemp("fox") / "rec"
    sim = AlmaSim("heavy", "flat")
    sim.step(40)  # a sim clock past zero: log times must still start at the wall clock
    rec = Recorder(path, sim)
    for k in range(12):
        sim.step(7)
        if k == 6:
            sim.set_arm("light")
        rec.log()
    rec.signals.close()
    return path


def test_signal_log_schemas_and_wall_clock(recording: Path) -> None:
    """Every channel carries its topic's JSON schema and every message validates against
    it; log times are the recording's start (wall clock) plus the sim time since."""
    import jsonschema
    from mcap.reader import make_reader

    meta = json.loads((recording / "meta.json").read_text())
    with open(recording / "signals.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {c.topic: json.loads(summary.schemas[c.schema_id].data) for c in
                   summary.channels.values()}  # fmt: skip
        assert all(s["type"] == "object" and "t" in s["properties"] for s in schemas.values())
        assert set(schemas["/state"]["properties"]) >= {"base_pos", "q_legs", "q_arm"}
        n = 0
        for _, ch, msg in reader.iter_messages():
            m = json.loads(msg.data)
            jsonschema.validate(m, schemas[ch.topic])
            expect = meta["started_unix"] + (m["t"] - meta["sim_time"])
            assert msg.log_time * 1e-9 == pytest.approx(expect, abs=1e-6)
            n += 1
    assert n >= 12 * 7
    assert abs(meta["started_unix"] - time.time()) < 600  # a 2020s date, not 1970


@pytest.mark.slow
def test_foxglove_export(recording: Path) -> None:
    """The export holds a transform per body per frame at MuJoCo's kinematics of the
    recorded state, the robot's meshes (binary glTF, resent on the arm change), the
    wrench arrows and the target, all in Foxglove's schemas."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    from lab.recording.foxglove import export_foxglove
    from lab.recording.signals import read_stamped
    from lab.robot import build_alma

    res = export_foxglove(recording)
    assert res.frames == 12
    states = [(m, ns) for topic, m, ns in read_stamped(recording / "signals.mcap")
              if topic == "/state"]  # fmt: skip
    bodies = {a: {b.name for b in build_alma(a).bodies} for a in ("heavy", "light")}
    with open(res.path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        kinds = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert kinds["/tf"] == "foxglove.FrameTransforms"
        for t in ("/scene/robot", "/scene/terrain", "/scene/wrench", "/scene/target"):
            assert kinds[t] == "foxglove.SceneUpdate"
        assert kinds["/state"] == "alma_lab.State"
        tfs, robots, arrows = [], [], []
        for _, ch, msg, dec in reader.iter_decoded_messages(topics=[
                "/tf", "/scene/robot", "/scene/wrench"]):  # fmt: skip
            if ch.topic == "/tf":
                tfs.append((msg.log_time, dec))
            elif ch.topic == "/scene/robot":
                robots.append(dec)
            elif ch.topic == "/scene/wrench":
                arrows.append(dec)
    assert len(tfs) == 12
    for k, ((ns, dec), (state, ns_state)) in enumerate(zip(tfs, states, strict=True)):
        assert ns == ns_state
        names = {tf.child_frame_id for tf in dec.transforms}
        assert names == bodies["heavy" if k < 6 else "light"]
        assert all(tf.parent_frame_id == "world" for tf in dec.transforms)
        base = next(tf for tf in dec.transforms if tf.child_frame_id == "base")
        p, q = base.translation, base.rotation
        np.testing.assert_allclose([p.x, p.y, p.z], state["base_pos"], atol=1e-9)
        np.testing.assert_allclose([q.w, q.x, q.y, q.z], state["base_quat_wxyz"], atol=1e-9)
    assert len(robots) == 2  # the first frame's, then the light arm's
    for upd in robots:
        assert upd.entities and all(e.frame_locked for e in upd.entities)
        assert all(m.data[:4] == b"glTF" for e in upd.entities for m in e.models)
    assert len(arrows) == 12 and all(len(a.entities[0].arrows) >= 5 for a in arrows)


def test_foxglove_export_refuses_a_non_recording(tmp_path: Path) -> None:
    from lab.recording.foxglove import export_foxglove

    with pytest.raises(FileNotFoundError, match=r"no signals\.mcap"):
        export_foxglove(tmp_path)
    assert list(tmp_path.iterdir()) == []  # nothing written
