"""Visual meshes of ALMA for the browser: one ``trimesh.Trimesh`` per body, in body frame.

ANYmal's Collada (.dae) visuals come from example-robot-data (read with trimesh +
pycollada; their textures are baked to per-vertex colours); the arm and payloads, which
have no meshes, are drawn from their primitive shapes. Loading all ANYmal meshes takes
~2 s, so results are cached per file.
"""

from __future__ import annotations

import functools

import numpy as np
import trimesh
from trimesh.visual import ColorVisuals

from lab.robot.description import Geom, RobotDescription
from lab.robot.spatial import Pose


@functools.cache
def _load_dae(path: str) -> trimesh.Trimesh:
    mesh = trimesh.load(path, force="mesh")
    assert isinstance(mesh, trimesh.Trimesh)
    to_color = getattr(mesh.visual, "to_color", None)
    if callable(to_color):  # texture -> per-vertex colours
        mesh.visual = to_color()  # pyright: ignore[reportAttributeAccessIssue]
    else:  # an untextured file: a neutral grey
        mesh.visual = ColorVisuals(mesh, vertex_colors=[150, 150, 150, 255])
    return mesh


def _transform(pose: Pose) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = pose.R
    T[:3, 3] = pose.p
    return T


def _primitive(g: Geom) -> trimesh.Trimesh:
    if g.kind == "box":
        m = trimesh.creation.box(extents=2.0 * np.asarray(g.size))
    elif g.kind == "sphere":
        m = trimesh.creation.icosphere(subdivisions=2, radius=g.size[0])
    elif g.kind == "capsule":
        m = trimesh.creation.capsule(height=2.0 * g.size[1], radius=g.size[0], count=[16, 8])
    elif g.kind == "cylinder":
        m = trimesh.creation.cylinder(radius=g.size[0], height=2.0 * g.size[1], sections=20)
    else:
        raise ValueError(f"not a primitive geom kind: {g.kind!r}")
    rgba = (np.asarray(g.rgba) * 255).astype(np.uint8)
    m.visual = ColorVisuals(m, vertex_colors=np.tile(rgba, (len(m.vertices), 1)))
    return m


def body_meshes(desc: RobotDescription, use_meshes: bool = True) -> dict[str, trimesh.Trimesh]:
    """Body name -> one coloured mesh in that body's frame.

    Bodies with .dae visuals use them (when ``use_meshes``); every other body is drawn from
    its visual primitives, or its collision primitives when it has no visual at all.
    """
    out: dict[str, trimesh.Trimesh] = {}
    for b in desc.bodies:
        parts: list[trimesh.Trimesh] = []
        dae = [g for g in b.geoms if g.kind == "mesh" and g.mesh_file]
        if use_meshes and dae:
            for g in dae:
                assert g.mesh_file is not None
                m = _load_dae(g.mesh_file).copy()
                m.apply_scale(g.mesh_scale)
                m.apply_transform(_transform(g.pose))
                parts.append(m)
            # Arm pieces merged into ANYmal bodies (e.g. the arm base link) have no .dae.
            parts.extend(
                _primitive(g).apply_transform(_transform(g.pose))
                for g in b.geoms
                if g.kind != "mesh" and g.visual and g.name.startswith(("arm_", "ee_"))
            )
        else:
            prims = [g for g in b.geoms if g.kind != "mesh" and g.visual]
            prims = prims or [g for g in b.geoms if g.kind != "mesh" and g.collision]
            parts.extend(_primitive(g).apply_transform(_transform(g.pose)) for g in prims)
        if parts:
            merged = trimesh.util.concatenate(parts) if len(parts) > 1 else parts[0]
            assert isinstance(merged, trimesh.Trimesh)
            out[b.name] = merged
    return out
