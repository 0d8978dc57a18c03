"""Draw a recording's ``scene.viser`` from its signal log: the one writer of scenes.

    python -m lab.recording.reconstruct PATH [--force]

The live recorder (``lab.recording.recorder``) only streams ``signals.mcap``; when a recording
stops it runs this in a separate process. A session killed hard (``kill -9``, power loss)
leaves ``signals.mcap`` flushed up to its last second and no ``scene.viser``;
``python app.py --replay PATH`` runs this by itself then. The signal log holds the whole
robot state of every frame (base pose, leg and arm joints), the end-effector target, the
predicted and measured wrenches, the plan's end-effector path and the arm/scene changes,
so the scene is drawn from it: the robot's bodies from MuJoCo's kinematics, the terrain,
the target, the wrench arrows (at the scales in ``meta.json``) and the planned path. A
log cut short is first rewritten with its index (``recording.repair_signals``).

Frames are read one at a time and their messages go straight to disk
(``scene_file.SceneFileWriter``): drawing a recording of any length takes the same
memory. The bodies' poses and the per-frame arrows and path are written as viser
messages without passing through the scene's handles, which cost far more per frame than
the kinematics.
"""

from __future__ import annotations

import itertools
import json
import socket
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tyro
from tqdm import tqdm

from lab.recording.scene_file import SceneFileWriter
from lab.recording.signals import TWIN_PREFIX, message_counts, read_signals, repair_signals


@dataclass
class Frame:
    """One recorded frame: the messages that share one sim time."""

    t: float
    state: dict
    target: dict | None = None
    predicted: dict | None = None
    measured: dict | None = None
    decoded: dict | None = None
    mpc: dict | None = None
    events: list[dict] = field(default_factory=list)
    twin: Frame | None = None  # compare mode's second robot's messages of this frame


def frames_of(path: Path) -> Iterator[Frame]:
    """The frames of ``signals.mcap`` in time order (a frame starts at each ``/state``).
    ``Recorder.log`` writes a frame's ``/state`` first and then the events of the sim
    steps before it, so an event belongs to the frame whose ``/state`` precedes it: that
    state already shows its effect (a new arm, a new scene). Events logged before any
    ``/state`` go to the first frame."""
    frame: Frame | None = None
    early: list[dict] = []
    for topic, m in read_signals(path):
        if topic.startswith(TWIN_PREFIX + "/"):
            if frame is not None:
                sub = topic[len(TWIN_PREFIX) :]
                if sub == "/state":
                    frame.twin = Frame(t=float(m["t"]), state=m)
                elif frame.twin is not None:
                    _attach(frame.twin, sub, m)
            continue
        if topic == "/state":
            if frame is not None:
                yield frame
            frame = Frame(t=float(m["t"]), state=m, events=early)
            early = []
        elif topic == "/event":
            (frame.events if frame is not None else early).append(m)
        elif frame is not None:
            _attach(frame, topic, m)
    if frame is not None:
        yield frame


_FIELDS = {"/target": "target", "/wrench/predicted": "predicted",
           "/wrench/measured": "measured", "/wrench/decoded": "decoded", "/mpc": "mpc"}  # fmt: skip


def _attach(frame: Frame, topic: str, m: dict) -> None:
    """Put a robot channel's message (not ``/state``) on ``frame``."""
    name = _FIELDS.get(topic)
    if name is not None:
        setattr(frame, name, m)


def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Drawer:
    """Draws recorded frames into a viser scene (no simulation, kinematics only)."""

    def __init__(
        self,
        server,
        arm: str,
        scene: str,
        use_meshes: bool,
        prefix: str = "",
        offset_w: np.ndarray | None = None,
    ):
        """``prefix`` goes before every node name (``/twin`` for compare mode's second
        robot, which draws no grid) and ``offset_w`` is added to every position."""
        import mujoco

        from lab.robot.conventions import JointLayout

        self._mj = mujoco
        self.server, self.use_meshes = server, use_meshes
        self.prefix = prefix
        self.offset = np.zeros(3) if offset_w is None else np.asarray(offset_w, dtype=float)
        self._JointLayout = JointLayout
        self.handles: dict[int, object] = {}
        self.arm = self.scene = ""
        self.set_scene(scene)
        self.set_arm(arm)
        self.reach = server.scene.add_icosphere(f"{prefix}/target_reachable", radius=0.03,
                                                color=(30, 180, 80))  # fmt: skip
        self.target_sent = np.full(3, np.nan)

    def set_scene(self, scene: str) -> None:
        from lab.app.drawing import add_ground
        from lab.terrain import load_scene

        sc = load_scene(scene)
        self.terrain = sc.build_grid().heightfield if sc.kind == "curriculum" else sc.build()
        # one grid is wide enough for both robots: the twin's prefix adds none
        add_ground(self.server.scene, f"{self.prefix}/ground", self.terrain, self.offset,
                   grid=not self.prefix)  # fmt: skip
        self.scene = scene
        if self.arm:
            self.set_arm(self.arm)  # the model carries the terrain

    def set_arm(self, arm: str) -> None:
        from lab.robot import build_alma
        from lab.robot.meshes import body_meshes
        from lab.robot.mujoco_model import build_mujoco

        for h in self.handles.values():
            h.remove()  # type: ignore[attr-defined]
        desc = build_alma(arm)
        self.model = build_mujoco(desc, self.terrain)
        self.data = self._mj.MjData(self.model)
        self.layout = self._JointLayout.of(desc)
        self.base_body = self.model.body("base").id
        self.handles = {
            self.model.body(name).id: self.server.scene.add_mesh_trimesh(
                f"{self.prefix}/robot/{name}", mesh, cast_shadow=False, receive_shadow=False
            )
            for name, mesh in body_meshes(desc, use_meshes=self.use_meshes).items()
        }
        self.body_ids = np.array(list(self.handles), dtype=int)
        self.body_names = [h.name for h in self.handles.values()]  # type: ignore[attr-defined]
        self.sent = np.full((len(self.body_ids), 7), np.nan)  # last pose written per body
        self.arm = arm

    def sync(self, other: _Drawer) -> None:
        """Take ``other``'s arm and scene (the second robot's follow the first's)."""
        if other.scene != self.scene:
            self.set_scene(other.scene)
        if other.arm != self.arm:
            self.set_arm(other.arm)

    def draw(self, f: Frame, f_scale: float, t_scale: float, writer: SceneFileWriter) -> None:
        """Draw frame ``f``: its events first (an arm or scene change), then the bodies'
        poses (those that moved since the last frame, by viser's own tolerance), the
        wrench arrows, the planned path and the target."""
        from viser import _messages as M

        from lab.app.drawing import ARROW_STYLE, PLAN_COLOR, PLAN_THICKNESS, wrench_segments

        for ev in f.events:
            detail = ev.get("detail", {})
            if ev.get("kind") == "arm" and detail.get("to"):
                self.set_arm(str(detail["to"]))
            elif ev.get("kind") == "scene" and detail.get("to"):
                self.set_scene(str(detail["to"]))
        s, d, L = f.state, self.data, self.layout
        d.qpos[L.base_q] = np.concatenate([s["base_pos"], s["base_quat_wxyz"]])
        d.qpos[L.leg_q] = s["q_legs"]
        if L.arm_q.stop > L.arm_q.start and len(s["q_arm"]) == L.arm_q.stop - L.arm_q.start:
            d.qpos[L.arm_q] = s["q_arm"]
        self._mj.mj_kinematics(self.model, d)
        pose = np.concatenate([d.xpos[self.body_ids] + self.offset, d.xquat[self.body_ids]], 1)
        moved = ~np.all(np.isclose(pose, self.sent), axis=1)
        if moved.any():
            writer.set_poses([n for n, m in zip(self.body_names, moved, strict=True) if m],
                             pose[moved, :3], pose[moved, 3:])  # fmt: skip
            self.sent[moved] = pose[moved]
        origin = d.xpos[self.base_body] + self.offset
        R = d.xmat[self.base_body].reshape(3, 3).copy()
        if f.predicted is not None:
            pred = np.asarray(f.predicted["wrench_base"], dtype=float)
            meas = None
            if f.measured is not None:
                meas = np.asarray(f.measured["wrench_base"], dtype=float)
            dec = None
            if f.decoded is not None and f.decoded.get("wrench_base") is not None:
                dec = np.asarray(f.decoded["wrench_base"], dtype=float)
            pts, cols = wrench_segments(origin, R, pred, meas, f_scale, t_scale, dec)
            props = M.ArrowProps(points=pts.astype(np.float32), colors=cols.astype(np.uint8),
                                 scale=1.0, **ARROW_STYLE)  # fmt: skip
            writer.add_node(M.ArrowMessage(f"{self.prefix}/wrench", props=props))
        plan = np.asarray((f.mpc or {}).get("ee_plan_world") or [], dtype=float)
        if plan.ndim == 2 and plan.shape[0] > 1 and plan.shape[1] == 3:
            plan = plan + self.offset
            seg = np.stack([plan[:-1], plan[1:]], axis=1).astype(np.float32)
            props = M.LineSegmentsProps(points=seg, colors=np.array(PLAN_COLOR, dtype=np.uint8),
                                        thickness=PLAN_THICKNESS, thickness_units="world",
                                        scale=1.0)  # fmt: skip
            writer.add_node(M.LineSegmentsMessage(f"{self.prefix}/plan", props=props))
        if f.target is not None:
            p = np.asarray(f.target["ee_target_world"], dtype=float) + self.offset
            if not np.allclose(p, self.target_sent):
                writer.set_poses([f"{self.prefix}/target_reachable"], p[None],
                                 np.array([[1.0, 0, 0, 0]]))  # fmt: skip
                self.target_sent = p


def reconstruct(
    path: Path,
    out: Path | None = None,
    f_scale: float | None = None,
    t_scale: float | None = None,
    use_meshes: bool = True,
    progress: bool = False,
) -> Path:
    """Write ``out`` (default ``PATH/scene.viser``) from ``PATH/signals.mcap`` (repaired
    first when it lacks its index); returns it. Arrow scales default to ``meta.json``'s;
    ``progress`` shows a progress bar over the frames on stderr. Raises ValueError when
    the directory holds no readable signal log."""
    import viser

    from lab.app.drawing import ARROW_SCALE

    path = Path(path)
    signals, meta_file = path / "signals.mcap", path / "meta.json"
    if not signals.is_file():
        raise ValueError(f"{path}: no signals.mcap here (is it a recording directory?)")
    meta = json.loads(meta_file.read_text()) if meta_file.is_file() else {}
    f_scale = float(f_scale or meta.get("f_scale") or ARROW_SCALE)
    t_scale = float(t_scale or meta.get("t_scale") or ARROW_SCALE)
    repair_signals(signals)
    frames = frames_of(signals)
    first = next(frames, None)
    if first is None:
        raise ValueError(f"{signals}: holds no /state message (nothing to draw)")
    arm = str(meta.get("arm", "heavy"))
    if len(first.state.get("q_arm", [])) == 0:
        arm = "none"
    out = path / "scene.viser" if out is None else Path(out)
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        # the model starts as meta.json says; each frame applies its events first
        drawer = _Drawer(server, arm, str(meta.get("scene", "flat")), use_meshes)
        twin_meta = meta.get("twin") or {}
        twin: _Drawer | None = None  # compare mode's second robot, from its first frame
        total = message_counts(signals).get("/state")
        bar = tqdm(total=total, unit="frame", desc=f"drawing {out.name}", disable=not progress)
        with SceneFileWriter(server, out) as writer, bar:
            prev = None
            for f in itertools.chain([first], frames):  # one frame in memory at a time
                if prev is not None:
                    writer.sleep(max(0.0, f.t - prev.t))
                drawer.draw(f, f_scale, t_scale, writer)
                if f.twin is not None:
                    if twin is None:
                        off = np.asarray(twin_meta.get("offset_w", [0.0, 3.0, 0.0]), float)
                        twin = _Drawer(server, drawer.arm, drawer.scene, use_meshes,
                                       TWIN_PREFIX, off)  # fmt: skip
                    twin.sync(drawer)
                    twin.draw(f.twin, f_scale, t_scale, writer)
                bar.update()
                prev = f
    finally:
        server.stop()
    return out


@dataclass
class ReconstructArgs:
    """Draw a recording's scene.viser from its signals.mcap."""

    path: tyro.conf.Positional[Path]  # the recording directory
    force: bool = False  # overwrite an existing scene.viser


def main() -> None:
    a = tyro.cli(ReconstructArgs)
    if (a.path / "scene.viser").exists() and not a.force:
        raise SystemExit(f"{a.path}/scene.viser exists; pass --force to rebuild it")
    try:
        out = reconstruct(a.path, progress=sys.stderr.isatty())
    except ValueError as e:
        raise SystemExit(str(e)) from None
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
