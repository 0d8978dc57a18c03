"""The ``.viser`` writer: the same file content as viser's own serializer, and memory that
does not grow with the number of frames drawn."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import viser

from lab.recording.reconstruct import free_port
from lab.recording.scene_file import SceneFileWriter, read_viser, read_viser_buffers
from lab.recording.signals import SignalLog


def _resolved(path: Path) -> tuple[float, list]:
    """The file's duration and its messages with binary placeholders replaced by the
    buffers' (dtype, bytes): comparable whatever the buffers' order or merging."""
    scene, bufs = read_viser(path), read_viser_buffers(path)

    def res(x):
        if isinstance(x, dict):
            if "__binary_index" in x:
                return ("buffer", x["dtype"], bufs[x["__binary_index"]])
            return {k: res(v) for k, v in x.items()}
        if isinstance(x, list):
            return [res(v) for v in x]
        return x

    return scene["durationSeconds"], [(t, res(m)) for t, m in scene["messages"]]


def _frame_geometry(k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(k)
    pos = rng.normal(size=(3, 3))
    quat = rng.normal(size=(3, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    arrows = rng.normal(size=(4, 2, 3)).astype(np.float32)
    plan = rng.normal(size=(6, 2, 3)).astype(np.float32)
    return pos, quat, arrows, plan


COLORS = np.array([[200, 30, 30], [40, 60, 200], [20, 160, 60], [170, 60, 200]], np.uint8)
NAMES = ["/robot/a", "/robot/b", "/robot/c"]


def test_writer_writes_what_viser_serializer_writes(tmp_path):
    """Drawn through viser's scene API and serializer, and through ``SceneFileWriter``
    (its direct pose and message writes): the same messages at the same times, with the
    same buffer contents, after a scene state that existed before recording started."""
    from viser import _messages as M

    frames = [_frame_geometry(k) for k in range(6)]

    def setup(server):
        server.scene.add_box("/before", dimensions=(1, 2, 3), color=(1, 2, 3))
        return [server.scene.add_icosphere(n, radius=0.1) for n in NAMES]

    s1 = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    handles = setup(s1)
    ser = s1.get_scene_serializer()
    for k, (pos, quat, arrows, plan) in enumerate(frames):
        for h, p, q in zip(handles, pos, quat, strict=True):
            h.position, h.wxyz = p, q
        s1.scene.add_arrows("/wrench", arrows, COLORS, shaft_radius=0.016, head_radius=0.04,
                            head_length=0.08)  # fmt: skip
        s1.scene.add_line_segments("/plan", plan, (250, 140, 0), thickness=0.006)
        if k + 1 < len(frames):
            ser.insert_sleep(1 / 30)
    (tmp_path / "viser.viser").write_bytes(ser.serialize())
    s1.stop()

    s2 = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    setup(s2)
    with SceneFileWriter(s2, tmp_path / "ours.viser") as w:
        for k, (pos, quat, arrows, plan) in enumerate(frames):
            w.set_poses(NAMES, pos, quat)
            w.add_node(M.ArrowMessage("/wrench", props=M.ArrowProps(
                points=arrows, colors=COLORS, shaft_radius=0.016, head_radius=0.04,
                head_length=0.08, scale=1.0)))  # fmt: skip
            w.add_node(M.LineSegmentsMessage("/plan", props=M.LineSegmentsProps(
                points=plan, colors=np.array((250, 140, 0), np.uint8), thickness=0.006,
                thickness_units="world", scale=1.0)))  # fmt: skip
            if k + 1 < len(frames):
                w.sleep(1 / 30)
    s2.stop()
    assert not (tmp_path / "ours.viser.tmp").exists()
    d_ref, ref = _resolved(tmp_path / "viser.viser")
    d_ours, ours = _resolved(tmp_path / "ours.viser")
    assert d_ours == pytest.approx(d_ref) == pytest.approx(5 / 30)
    assert len(ours) == len(ref) > 6 * (2 * len(NAMES) + 2)
    for (t1, m1), (t2, m2) in zip(ref, ours, strict=True):
        assert t2 == pytest.approx(t1) and m1 == m2, (m1, m2)
    assert read_viser(tmp_path / "ours.viser")["viserVersion"] == viser.__version__


def test_an_exception_while_drawing_leaves_no_file(tmp_path):
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        with (
            pytest.raises(RuntimeError, match="boom"),
            SceneFileWriter(server, tmp_path / "s.viser") as w,
        ):
            w.set_poses(["/a"], np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]))
            raise RuntimeError("boom")
    finally:
        server.stop()
    assert list(tmp_path.iterdir()) == []


def _fake_recording(path: Path, n_frames: int) -> None:
    """A recording of ``n_frames`` 30 Hz frames of a walking heavy-arm robot on flat
    ground (the topics and fields the scene is drawn from)."""
    import json

    path.mkdir()
    (path / "meta.json").write_text(json.dumps({"arm": "heavy", "scene": "flat"}))
    log = SignalLog(path / "signals.mcap")
    rng = np.random.default_rng(0)
    for k in range(n_frames):
        t = k / 30
        q_legs, q_arm = 0.1 * np.sin(t + np.arange(12)), 0.2 * np.cos(t + np.arange(4))
        log.write("/state", t, base_pos=[0.3 * t, 0.0, 0.55], base_quat_wxyz=[1.0, 0, 0, 0],
                  q_legs=q_legs, q_arm=q_arm)  # fmt: skip
        log.write("/target", t, ee_target_world=[0.5 + 0.1 * (k // 150), 0.0, 1.0])
        log.write("/wrench/predicted", t, wrench_base=rng.normal(size=(5, 6)) * 20)
        log.write("/wrench/measured", t, wrench_base=rng.normal(size=6) * 20)
        log.write("/mpc", t, ee_plan_world=(rng.normal(size=(20, 3)) * 0.1).tolist())
        if k % 30 == 29:  # a chunk per second, as the live recorder's wall-clock flush
            log.flush()
    log.close()


_PEAKS = """
import gc, json, sys, tracemalloc
from pathlib import Path
from lab.recording.reconstruct import reconstruct
peaks = {}
for d in sys.argv[1:] * 2:  # each twice: the lower peak of the two counts
    gc.collect()
    tracemalloc.start()
    reconstruct(Path(d), use_meshes=False)
    peaks[d] = min(peaks.get(d, 1 << 62), tracemalloc.get_traced_memory()[1])
    tracemalloc.stop()
print(json.dumps(peaks))
"""


@pytest.mark.slow
def test_drawing_a_recording_costs_memory_independent_of_its_length(tmp_path):
    """The Python memory peak of drawing a recording's scene grows by less than 100 B per
    frame from 300 to 1500 frames (a 60-minute recording has 108000 frames: < 11 MB).
    The peaks are traced in a fresh interpreter, so what the rest of the suite left in
    memory does not count; it measured 40-42 B/frame."""
    recs = {n: tmp_path / f"rec{n}" for n in (30, 300, 1500)}  # the first draw warms caches
    for n, rec in recs.items():
        _fake_recording(rec, n)
    out = subprocess.run([sys.executable, "-c", _PEAKS, *map(str, recs.values())],
                         capture_output=True, text=True, timeout=600, check=True)  # fmt: skip
    peaks = {n: json.loads(out.stdout.splitlines()[-1])[str(rec)] for n, rec in recs.items()}
    for n, rec in recs.items():
        scene = read_viser(rec / "scene.viser")
        assert scene["durationSeconds"] == pytest.approx((n - 1) / 30)
        arrows = [m for _, m in scene["messages"] if m["type"] == "ArrowMessage"]
        assert len(arrows) == n
    per_frame = (peaks[1500] - peaks[300]) / 1200
    assert per_frame < 100, f"{per_frame:.0f} bytes per frame ({peaks})"
