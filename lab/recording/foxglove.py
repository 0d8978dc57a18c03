"""A recording as an MCAP file that Foxglove shows in 3-D: ``foxglove.mcap``.

    python -m lab.recording.foxglove PATH [--out FILE]

Written with Foxglove's own schemas (``foxglove-sdk``, protobuf-encoded), from the signal
log alone (as ``scene.viser`` is):

``/tf`` (``foxglove.FrameTransforms``)
    every frame, one transform ``world`` -> body for every body of the robot (MuJoCo's
    kinematics of the recorded base pose and joints); the second robot of compare mode
    under ``twin/<body>``, shifted by ``meta.json``'s ``twin.offset_w``.
``/scene/robot`` (``foxglove.SceneUpdate``)
    one entity per body, locked to its frame, holding the body's mesh as a binary glTF;
    sent again after an arm change.
``/scene/terrain``
    the ground's heightfield as a mesh, in ``world``.
``/scene/wrench``, ``/scene/target``
    every frame: the predicted wrench at its five horizons and the measured one as
    arrows from the base (the app's colours and scales); the target, the measured
    end-effector and the plan's end-effector path.
the signal topics
    ``/state``, ``/command``, ``/target``, ``/wrench/*``, ``/mpc``, ``/event`` (and the
    ``/twin`` ones) as typed JSON (``signals.SCHEMAS``), for plots.

Log times are the recording's log times (the wall clock at its start plus sim time), so
Foxglove's timeline shows when the session ran.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

import foxglove
import numpy as np
import tyro
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    ModelPrimitive,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)

from lab.recording.signals import TWIN_PREFIX, read_stamped, repair_signals, schema_of

TF_TOPIC = "/tf"
SCENE_TOPICS = ("/scene/robot", "/scene/terrain", "/scene/wrench", "/scene/target")
WORLD = "world"
DEFAULT_F_SCALE, DEFAULT_T_SCALE = 0.005, 0.02  # m per N, m per Nm (the app's defaults)


def _glb(mesh) -> bytes:
    buf = io.BytesIO()
    mesh.export(buf, file_type="glb")
    return buf.getvalue()


def _stamp(ns: int):

    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _quat_x_to(v: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w): the rotation taking +x onto the unit vector ``v``."""
    x = np.array([1.0, 0.0, 0.0])
    c = float(np.dot(x, v))
    if c < -1.0 + 1e-9:
        return 0.0, 0.0, 1.0, 0.0
    axis = np.cross(x, v)
    q = np.array([*axis, 1.0 + c])
    q /= np.linalg.norm(q)
    return float(q[0]), float(q[1]), float(q[2]), float(q[3])


class _Robot:
    """One recorded robot: its MuJoCo model for the kinematics and its meshes."""

    def __init__(self, arm: str, scene: str, prefix: str, offset: np.ndarray) -> None:
        import mujoco

        from lab.robot import build_alma
        from lab.robot.conventions import JointLayout
        from lab.robot.meshes import body_meshes
        from lab.robot.mujoco_model import build_mujoco
        from lab.terrain import load_scene

        sc = load_scene(scene)
        self.terrain = sc.build_grid().heightfield if sc.kind == "curriculum" else sc.build()
        self.desc = build_alma(arm)
        self.model = build_mujoco(self.desc, self.terrain)
        self.data = mujoco.MjData(self.model)
        self.layout = JointLayout.of(self.desc)
        self.meshes = body_meshes(self.desc)
        self.names = [b.name for b in self.desc.bodies]  # every body has a frame
        self.ids = np.array([self.model.body(n).id for n in self.names], dtype=int)
        self.prefix, self.offset = prefix, offset
        self.arm, self.scene = arm, scene

    def frame(self, name: str) -> str:
        return f"{self.prefix}{name}"

    def poses(self, state: dict) -> tuple[np.ndarray, np.ndarray]:
        """Body positions (B, 3) and quaternions (B, 4, wxyz) of a ``/state`` message."""
        import mujoco

        d, L = self.data, self.layout
        d.qpos[L.base_q] = np.concatenate([state["base_pos"], state["base_quat_wxyz"]])
        d.qpos[L.leg_q] = state["q_legs"]
        if len(state["q_arm"]) == L.arm_q.stop - L.arm_q.start:
            d.qpos[L.arm_q] = state["q_arm"]
        mujoco.mj_kinematics(self.model, d)
        return d.xpos[self.ids] + self.offset, d.xquat[self.ids].copy()


@dataclass
class FoxgloveExport:
    """What ``export_foxglove`` wrote: the file, its frames and its time span (ns)."""

    path: Path
    frames: int
    bodies: int
    start_ns: int
    end_ns: int


class _Writer:
    """The channels of the export on a private ``foxglove.Context``."""

    def __init__(self, out: Path) -> None:

        self.ctx = foxglove.Context()
        self.mcap = foxglove.open_mcap(out, allow_overwrite=True, context=self.ctx)
        self.tf = FrameTransformsChannel(TF_TOPIC, context=self.ctx)
        self.scene = {t: SceneUpdateChannel(t, context=self.ctx) for t in SCENE_TOPICS}
        self.json: dict[str, foxglove.Channel] = {}

    def signal(self, topic: str, m: dict, ns: int) -> None:

        if topic not in self.json:
            self.json[topic] = foxglove.Channel(topic, schema=schema_of(topic), context=self.ctx)
        self.json[topic].log(m, log_time=ns)

    def close(self) -> None:
        self.mcap.close()


def _robot_update(r: _Robot, ns: int):

    ident = Pose(position=Vector3(x=0, y=0, z=0), orientation=Quaternion(x=0, y=0, z=0, w=1))
    ents = [
        SceneEntity(timestamp=_stamp(ns), frame_id=r.frame(n), id=r.frame(n), frame_locked=True,
                    models=[ModelPrimitive(pose=ident, scale=Vector3(x=1, y=1, z=1),
                                           media_type="model/gltf-binary", data=_glb(mesh))])
        for n, mesh in r.meshes.items()
    ]  # fmt: skip
    return SceneUpdate(entities=ents)


def _terrain_update(r: _Robot, ns: int):
    """The heightfield as a mesh, or flat ground as a 20 m square."""

    from lab.app.drawing import terrain_mesh

    o, one = r.offset, Vector3(x=1, y=1, z=1)
    ident = Quaternion(x=0, y=0, z=0, w=1)
    cubes, models = [], []
    if r.terrain is None:
        pose = Pose(position=Vector3(x=o[0], y=o[1], z=o[2] - 0.005), orientation=ident)
        cubes = [CubePrimitive(pose=pose, size=Vector3(x=20, y=20, z=0.01),
                                   color=Color(r=0.55, g=0.57, b=0.6, a=1.0))]  # fmt: skip
    else:
        pose = Pose(position=Vector3(x=o[0], y=o[1], z=o[2]), orientation=ident)
        models = [ModelPrimitive(pose=pose, scale=one, media_type="model/gltf-binary",
                                     data=_glb(terrain_mesh(r.terrain)))]  # fmt: skip
    ent = SceneEntity(timestamp=_stamp(ns), frame_id=WORLD, id=r.frame("terrain"), cubes=cubes,
                      models=models)  # fmt: skip
    return SceneUpdate(entities=[ent])


def _arrow_update(r: _Robot, frame: dict, pos: np.ndarray, quat: np.ndarray, ns: int,
                  f_scale: float, t_scale: float):  # fmt: skip
    """Arrows of the predicted and measured wrenches (``drawing.wrench_segments``)."""

    from lab.app.drawing import wrench_segments

    pred = frame.get("/wrench/predicted")
    if pred is None:
        return None
    meas = frame.get("/wrench/measured")
    base = r.names.index("base")
    w, x, y, z = quat[base]
    R = _rot_wxyz(np.array([w, x, y, z]))
    meas_b = None if meas is None else np.asarray(meas["wrench_base"], dtype=float)
    segs, cols = wrench_segments(pos[base], R, np.asarray(pred["wrench_base"], dtype=float),
                                 meas_b, f_scale, t_scale)  # fmt: skip
    arrows = []
    for (a, b), c in zip(segs, cols, strict=True):
        v = b - a
        n = float(np.linalg.norm(v))
        if not math.isfinite(n) or n < 1e-4:
            continue
        qx, qy, qz, qw = _quat_x_to(v / n)
        head = min(0.08, 0.4 * n)
        arrows.append(ArrowPrimitive(
            pose=Pose(position=Vector3(x=a[0], y=a[1], z=a[2]),
                      orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)),
            shaft_length=n - head, shaft_diameter=0.032, head_length=head, head_diameter=0.08,
            color=Color(r=c[0] / 255, g=c[1] / 255, b=c[2] / 255, a=1.0)))  # fmt: skip
    ent = SceneEntity(timestamp=_stamp(ns), frame_id=WORLD, id=r.frame("wrench"), arrows=arrows)
    return SceneUpdate(entities=[ent])


def _target_update(r: _Robot, frame: dict, ns: int):

    tgt, mpc = frame.get("/target"), frame.get("/mpc")
    spheres, lines = [], []
    ident = Quaternion(x=0, y=0, z=0, w=1)
    o = r.offset
    for key, col in (("ee_target_world", (0.86, 0.16, 0.16)), ("ee_world", (0.12, 0.47, 0.9))):
        p = None if tgt is None else tgt.get(key)
        if p is not None and np.all(np.isfinite(p)):
            spheres.append(SpherePrimitive(
                pose=Pose(position=Vector3(x=p[0] + o[0], y=p[1] + o[1], z=p[2] + o[2]),
                          orientation=ident),
                size=Vector3(x=0.05, y=0.05, z=0.05),
                color=Color(r=col[0], g=col[1], b=col[2], a=1.0)))  # fmt: skip
    path = [] if mpc is None else mpc.get("ee_plan_world") or []
    if len(path) >= 2:
        lines.append(LinePrimitive(
            type=LinePrimitiveLineType.LineStrip, thickness=0.006, scale_invariant=False,
            pose=Pose(position=Vector3(x=0, y=0, z=0), orientation=ident),
            points=[Point3(x=p[0] + o[0], y=p[1] + o[1], z=p[2] + o[2]) for p in path],
            color=Color(r=250 / 255, g=140 / 255, b=0.0, a=1.0)))  # fmt: skip
    ent = SceneEntity(timestamp=_stamp(ns), frame_id=WORLD, id=r.frame("target"),
                      spheres=spheres, lines=lines)  # fmt: skip
    return SceneUpdate(entities=[ent])


def _rot_wxyz(q: np.ndarray) -> np.ndarray:
    import mujoco

    R = np.empty(9)
    mujoco.mju_quat2Mat(R, q)
    return R.reshape(3, 3)


def _tf(r: _Robot, pos: np.ndarray, quat: np.ndarray, ns: int) -> list:
    return [FrameTransform(timestamp=_stamp(ns), parent_frame_id=WORLD, child_frame_id=r.frame(n),
                           translation=Vector3(x=p[0], y=p[1], z=p[2]),
                           rotation=Quaternion(x=q[1], y=q[2], z=q[3], w=q[0]))
            for n, p, q in zip(r.names, pos, quat, strict=True)]  # fmt: skip


def export_foxglove(path: Path, out: Path | None = None) -> FoxgloveExport:
    """Write recording ``path``'s Foxglove file (module doc) to ``out`` (default:
    ``path/foxglove.mcap``) and return what was written."""

    path = Path(path)
    log = path / "signals.mcap"
    if not log.is_file():
        raise FileNotFoundError(f"{path} is not a recording: it has no signals.mcap")
    meta = json.loads((path / "meta.json").read_text()) if (path / "meta.json").is_file() else {}
    repair_signals(log)
    out = Path(out) if out is not None else path / "foxglove.mcap"
    f_scale = float(meta.get("f_scale") or DEFAULT_F_SCALE)
    t_scale = float(meta.get("t_scale") or DEFAULT_T_SCALE)
    arm, scene = str(meta.get("arm", "heavy")), str(meta.get("scene", "flat"))
    twin_off = np.asarray((meta.get("twin") or {}).get("offset_w", [0.0, 0.0, 0.0]), dtype=float)
    robots = {"": _Robot(arm, scene, "", np.zeros(3))}
    w = _Writer(out)
    frames, first, last = 0, None, 0
    pending: dict[str, dict[str, dict]] = {}  # prefix -> topic -> message of the open frame
    stamp_of: dict[str, int] = {}

    def emit(prefix: str) -> None:
        nonlocal frames
        msgs = pending.pop(prefix, None)
        if not msgs or "/state" not in msgs:
            return
        ns = stamp_of[prefix]
        r = robots.get(prefix)
        if r is None:
            r = robots[prefix] = _Robot(robots[""].arm, robots[""].scene, "twin/", twin_off)
            w.scene["/scene/robot"].log(_robot_update(r, ns), log_time=ns)
        pos, quat = r.poses(msgs["/state"])
        w.tf.log(FrameTransforms(transforms=_tf(r, pos, quat, ns)), log_time=ns)
        arrows = _arrow_update(r, msgs, pos, quat, ns, f_scale, t_scale)
        if arrows is not None:
            w.scene["/scene/wrench"].log(arrows, log_time=ns)
        w.scene["/scene/target"].log(_target_update(r, msgs, ns), log_time=ns)
        frames += prefix == ""

    try:
        for topic, m, ns in read_stamped(log):
            if first is None:
                first = ns
                r0 = robots[""]
                w.scene["/scene/robot"].log(_robot_update(r0, ns), log_time=ns)
                w.scene["/scene/terrain"].log(_terrain_update(r0, ns), log_time=ns)
            last = max(last, ns)
            w.signal(topic, m, ns)
            prefix = TWIN_PREFIX if topic.startswith(TWIN_PREFIX + "/") else ""
            sub = topic[len(prefix) :]
            if topic == "/event":
                _on_event(m, robots, w, ns)
                continue
            if sub == "/state":
                emit(prefix)
                stamp_of[prefix] = ns
            pending.setdefault(prefix, {})[sub] = m
        for prefix in list(pending):
            emit(prefix)
    finally:
        w.close()
    bodies = len(robots[""].names)
    return FoxgloveExport(out, frames, bodies, first or 0, last)


def _on_event(m: dict, robots: dict[str, _Robot], w: _Writer, ns: int) -> None:
    """An arm or scene change rebuilds the robots' models and resends their meshes."""
    kind, detail = m.get("kind"), m.get("detail") or {}
    if kind not in ("arm", "scene") or not detail.get("to"):
        return
    for prefix, r in list(robots.items()):
        arm = str(detail["to"]) if kind == "arm" else r.arm
        scene = str(detail["to"]) if kind == "scene" else r.scene
        robots[prefix] = nr = _Robot(arm, scene, r.prefix, r.offset)
        w.scene["/scene/robot"].log(_robot_update(nr, ns), log_time=ns)
        if prefix == "" and kind == "scene":
            w.scene["/scene/terrain"].log(_terrain_update(nr, ns), log_time=ns)


@dataclass
class FoxgloveArgs:
    path: tyro.conf.Positional[Path]
    """a recording directory (holding signals.mcap and meta.json)"""
    out: Path | None = None
    """the file to write (default: PATH/foxglove.mcap)"""


def main() -> None:
    a = tyro.cli(
        FoxgloveArgs, description="Write a recording as an MCAP file Foxglove shows in 3-D."
    )
    try:
        res = export_foxglove(a.path, a.out)
    except (FileNotFoundError, ValueError) as e:
        raise SystemExit(f"error: {e}") from None
    span = (res.end_ns - res.start_ns) * 1e-9
    print(f"wrote {res.path}: {res.frames} frames, {res.bodies} bodies, {span:.1f} s")


if __name__ == "__main__":
    main()
