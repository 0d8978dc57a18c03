"""MP4 clips of recordings (``lab.video``)."""

from __future__ import annotations

import numpy as np
import pytest

from lab.video import VideoArgs, render


def test_bad_video_settings_say_what_is_wrong(tmp_path):
    with pytest.raises(ValueError, match=r"no signals\.mcap there"):
        render(VideoArgs(tmp_path))
    (tmp_path / "signals.mcap").write_bytes(b"")
    with pytest.raises(ValueError, match=r"width and height must be even \(H.264\), got 161x96"):
        render(VideoArgs(tmp_path, width=161, height=96))
    with pytest.raises(ValueError, match=r"fps must be in \[1, 120\], got 0"):
        render(VideoArgs(tmp_path, fps=0))


@pytest.mark.slow
def test_a_recording_renders_to_a_clip_of_the_asked_length_and_size(tmp_path):
    """Two simulated seconds recorded, the first 1.5 s rendered at 20 fps, 160x96: the clip
    read back has 30 frames of that size, not blank, and the robot moves between them."""
    import imageio_ffmpeg

    from lab.deploy.sim import AlmaSim
    from lab.recording.recorder import Recorder

    sim = AlmaSim("heavy", "flat")
    rec = Recorder(tmp_path / "rec", sim)
    sim.set_target(sim.ee_w + np.array([0.25, 0.0, 0.1]))
    for _ in range(80):  # 80 frames of 25 ms
        sim.step(5)
        rec.log()
    rec.close(wait=True)
    sim.close()
    out = tmp_path / "clip.mp4"
    n = render(VideoArgs(tmp_path / "rec", out=out, fps=20, width=160, height=96, seconds=1.5),
               progress=False)  # fmt: skip
    gen = imageio_ffmpeg.read_frames(str(out))
    meta = next(gen)
    frames = [np.frombuffer(f, np.uint8).reshape(96, 160, 3) for f in gen]
    assert n == len(frames) == 30 and tuple(meta["size"]) == (160, 96)
    assert min(float(f.mean()) for f in frames) > 20.0  # not black
    assert np.abs(frames[-1].astype(int) - frames[0].astype(int)).mean() > 0.5  # the arm moved
