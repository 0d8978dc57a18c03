"""A recording rendered to an MP4 clip with MuJoCo's offscreen renderer.

    python -m lab.video RECORDING --out clip.mp4 [--fps 30] [--width 960 --height 540]

Each frame of the recording's signal log (``lab.recording``) sets the robot's state (base
pose, leg and arm joints) in a MuJoCo model of its arm configuration on its scene, and is
drawn by ``mujoco.Renderer``: offscreen OpenGL through EGL (``MUJOCO_GL=egl``, Mesa's
software renderer where there is no GPU). The predicted wrench at t+0 is drawn as an
arrow at the base (red, the force, ``ARROW_M_PER_N`` metres per newton), the end-effector
target as a green sphere. The camera follows the base from ``distance`` m, ``azimuth`` and
``elevation`` degrees. Frames are taken at ``fps`` in sim time and written with
imageio-ffmpeg (H.264, yuv420p), with a progress bar.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

ARROW_M_PER_N = 0.004


@dataclass
class VideoArgs:
    """Render a recording to an MP4 clip."""

    recording: tyro.conf.Positional[Path]  # a recording directory (signals.mcap, meta.json)
    out: Path = Path("clip.mp4")
    fps: int = 30
    width: int = 960
    height: int = 540
    distance: float = 3.0  # m, the camera from the base
    azimuth: float = 135.0  # deg
    elevation: float = -20.0  # deg
    seconds: float = 0.0  # the first seconds of sim time only (0: all)


def _check(a: VideoArgs) -> None:
    if not (a.recording / "signals.mcap").is_file():
        raise ValueError(f"{a.recording}: no signals.mcap there (a recording directory?)")
    if not (1 <= a.fps <= 120):
        raise ValueError(f"fps must be in [1, 120], got {a.fps}")
    if not (16 <= a.width <= 3840 and 16 <= a.height <= 2160):
        raise ValueError(f"width and height must be 16-3840 and 16-2160, got {a.width}x{a.height}")
    if a.width % 2 or a.height % 2:
        raise ValueError(f"width and height must be even (H.264), got {a.width}x{a.height}")


def _arrow(scene, start: np.ndarray, vec: np.ndarray, rgba) -> None:
    """Add an arrow geom from ``start`` along ``vec`` (world) to ``scene``."""
    import mujoco

    if scene.ngeom >= scene.maxgeom or float(np.linalg.norm(vec)) < 1e-6:
        return
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3),
                        np.zeros(9), np.asarray(rgba, dtype=np.float32))  # fmt: skip
    mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_ARROW, 0.02, start, start + vec)
    scene.ngeom += 1


def _sphere(scene, at: np.ndarray, radius: float, rgba) -> None:
    import mujoco

    if scene.ngeom >= scene.maxgeom:
        return
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_SPHERE, np.full(3, radius), at,
                        np.eye(3).ravel(), np.asarray(rgba, dtype=np.float32))  # fmt: skip
    scene.ngeom += 1


def _use_egl() -> None:
    """EGL for MuJoCo's offscreen context unless ``MUJOCO_GL`` names another; also when
    MuJoCo was imported before (it reads the variable once, at import)."""
    if os.environ.get("MUJOCO_GL"):
        return
    os.environ["MUJOCO_GL"] = "egl"
    from mujoco.rendering.classic import gl_context

    if getattr(gl_context, "_MUJOCO_GL", "") != "egl":
        from mujoco.egl import GLContext

        gl_context.GLContext = GLContext  # type: ignore[attr-defined]


def render(a: VideoArgs, progress: bool = True) -> int:
    """Write ``a.out``; the number of frames written."""
    _check(a)
    _use_egl()
    import imageio_ffmpeg
    import mujoco
    from tqdm import tqdm

    from lab.deploy.world import build_world
    from lab.recording.reconstruct import frames_of
    from lab.recording.signals import message_counts
    from lab.robot.conventions import JointLayout

    meta = json.loads((a.recording / "meta.json").read_text())
    arm, scene = str(meta.get("arm", "heavy")), str(meta.get("scene", "flat"))
    desc, model, data, _ = build_world(arm, scene)
    L = JointLayout.of(desc)
    base = model.body("base").id
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, a.width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, a.height)
    renderer = mujoco.Renderer(model, a.height, a.width)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.distance, cam.azimuth, cam.elevation = a.distance, a.azimuth, a.elevation
    a.out.parent.mkdir(parents=True, exist_ok=True)
    writer = imageio_ffmpeg.write_frames(str(a.out), (a.width, a.height), fps=a.fps,
                                         codec="libx264", pix_fmt_out="yuv420p",
                                         macro_block_size=2)  # fmt: skip
    writer.send(None)
    signals = a.recording / "signals.mcap"
    total = message_counts(signals).get("/state", 0)
    bar = tqdm(total=total, desc="video", unit="frame", disable=not progress)
    n, next_t = 0, None
    try:
        for f in frames_of(signals):
            bar.update(1)
            if a.seconds and f.t > a.seconds:
                break
            next_t = f.t if next_t is None else next_t
            if f.t + 1e-9 < next_t:
                continue
            next_t += 1.0 / a.fps
            s = f.state
            data.qpos[L.base_q] = np.concatenate([s["base_pos"], s["base_quat_wxyz"]])
            data.qpos[L.leg_q] = s["q_legs"]
            if len(s["q_arm"]) == L.arm_q.stop - L.arm_q.start:
                data.qpos[L.arm_q] = s["q_arm"]
            mujoco.mj_kinematics(model, data)
            cam.lookat[:] = data.xpos[base]
            renderer.update_scene(data, cam)
            R = data.xmat[base].reshape(3, 3)
            if f.predicted is not None:
                w0 = np.asarray(f.predicted["wrench_base"], dtype=float)[0]
                top = data.xpos[base] + np.array([0.0, 0.0, 0.35])
                _arrow(renderer.scene, top, ARROW_M_PER_N * (R @ w0[:3]), (0.85, 0.15, 0.1, 1.0))
            if f.target is not None:
                _sphere(renderer.scene, np.asarray(f.target["ee_target_world"], dtype=float),
                        0.03, (0.15, 0.7, 0.3, 1.0))  # fmt: skip
            writer.send(np.ascontiguousarray(renderer.render()))
            n += 1
    finally:
        writer.close()
        bar.close()
        renderer.close()
    return n


def main() -> None:
    a = tyro.cli(VideoArgs)
    try:
        n = render(a)
    except ValueError as e:
        raise SystemExit(str(e)) from None
    print(f"{a.out}: {n} frames, {n / a.fps:.1f} s at {a.fps} fps, {a.width}x{a.height}")


if __name__ == "__main__":
    sys.exit(main())
