"""ANYmal C from the ``example-robot-data`` URDF, as ``Body`` objects of our description.

The URDF has 78 links, most attached by fixed joints (shells, cameras, drive housings).
We merge every fixed-jointed link into its moving parent (inertias combined with the
parallel-axis theorem, visuals and collision shapes re-expressed in the parent frame, the
link frame kept as a named site), which leaves 13 bodies: the base and 3 per leg.
URDF collision cylinders become capsules of the same radius and length (cheaper contacts in
MuJoCo, and capsules are what Pinocchio/MuJoCo both treat natively).
"""

from __future__ import annotations

import dataclasses
import functools
import xml.etree.ElementTree as ET
from importlib import metadata
from pathlib import Path

import numpy as np

from lab.robot import constants as C
from lab.robot.description import Body, Geom, Joint
from lab.robot.spatial import Inertial, Pose


def anymal_package_dir() -> Path:
    """The ``anymal_c_simple_description`` folder inside the installed example-robot-data."""
    try:
        dist = metadata.distribution(C.ANYMAL_URDF_PACKAGE)
    except metadata.PackageNotFoundError as e:  # pragma: no cover - install problem
        raise RuntimeError(
            "example-robot-data is not installed; run `pip install -e .` in the repo root"
        ) from e
    path = Path(str(dist.locate_file(C.ANYMAL_URDF_SUBDIR)))
    if not (path / C.ANYMAL_URDF_FILE).is_file():  # pragma: no cover - install problem
        raise RuntimeError(f"ANYmal C URDF not found under {path}")
    return path


def anymal_urdf_path() -> Path:
    return anymal_package_dir() / C.ANYMAL_URDF_FILE


def _floats(text: str | None, n: int, default: float = 0.0) -> np.ndarray:
    if text is None:
        return np.full(n, default)
    vals = np.array([float(v) for v in text.split()])
    if vals.shape != (n,):
        raise ValueError(f"expected {n} numbers, got {text!r}")
    return vals


def _origin(elem: ET.Element | None) -> Pose:
    if elem is None:
        return Pose.identity()
    return Pose.from_xyz_rpy(_floats(elem.get("xyz"), 3), _floats(elem.get("rpy"), 3))


def _inertial(link: ET.Element) -> Inertial:
    el = link.find("inertial")
    if el is None:
        return Inertial.zero()
    origin = _origin(el.find("origin"))
    mass_el, inertia_el = el.find("mass"), el.find("inertia")
    mass = float(mass_el.get("value", "0")) if mass_el is not None else 0.0
    keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
    a = {k: float(inertia_el.get(k, "0")) if inertia_el is not None else 0.0 for k in keys}
    I = np.array(
        [
            [a["ixx"], a["ixy"], a["ixz"]],
            [a["ixy"], a["iyy"], a["iyz"]],
            [a["ixz"], a["iyz"], a["izz"]],
        ]
    )
    if link.get("name") in C.SINGULAR_INERTIA_LINKS:
        I = np.diag(np.diag(I))
    # URDF gives the inertia in the inertial frame (at the COM, rotated by rpy).
    return Inertial(mass, origin.p, origin.R @ I @ origin.R.T)


def _geoms(link: ET.Element, package_dir: Path) -> list[Geom]:
    name = link.get("name", "")
    out: list[Geom] = []
    for tag, collision in (("collision", True), ("visual", False)):
        for k, el in enumerate(link.findall(tag)):
            pose = _origin(el.find("origin"))
            g = el.find("geometry")
            if g is None or len(g) == 0:
                continue
            shape = g[0]
            gname = f"{name}_{tag}{k}"
            if collision and shape.tag == "sphere" and name.endswith("_FOOT"):
                gname = f"{name[:2]}_foot"  # the contact sphere, e.g. LF_foot
            if shape.tag == "box":
                half = tuple(0.5 * _floats(shape.get("size"), 3))
                out.append(Geom(gname, "box", half, pose, collision, not collision))
            elif shape.tag == "sphere":
                r = float(shape.get("radius", "0"))
                out.append(Geom(gname, "sphere", (r,), pose, collision, not collision))
            elif shape.tag == "cylinder":
                r, length = float(shape.get("radius", "0")), float(shape.get("length", "0"))
                kind = "capsule" if collision else "cylinder"
                out.append(Geom(gname, kind, (r, 0.5 * length), pose, collision, not collision))
            elif shape.tag == "mesh" and not collision:
                fname = shape.get("filename", "")
                rel = fname.split("anymal_c_simple_description/", 1)[-1]
                sx, sy, sz = (float(v) for v in _floats(shape.get("scale"), 3, 1.0))
                scale = (sx, sy, sz)
                mesh = str(package_dir / rel)
                out.append(
                    Geom(gname, "mesh", (), pose, False, True, mesh_file=mesh, mesh_scale=scale)
                )
    return out


@functools.cache
def _parsed() -> tuple[dict[str, ET.Element], list[ET.Element]]:
    root = ET.parse(anymal_urdf_path()).getroot()
    links = {el.get("name", ""): el for el in root.findall("link")}
    joints = root.findall("joint")
    return links, joints


# The URDF collision shapes we simulate by default ("simple"): trunk box, the two face
# boxes, per leg the thigh box, the lower-leg tube and the foot sphere. The others (side
# cylinders of the trunk, drive housings, lidar cage) only ever touch the ground once the
# robot has fallen, which ends a training episode anyway, and cost contact time.
SIMPLE_COLLISION = (
    "base_collision0",
    "face_front_collision0",
    "face_rear_collision0",
    *(f"{leg}_thigh_fixed_collision1" for leg in C.LEGS),
    *(f"{leg}_FOOT_collision0" for leg in C.LEGS),
    *(f"{leg}_foot" for leg in C.LEGS),
)


def _leg_joint(j: ET.Element) -> Joint:
    """A URDF revolute (or continuous) joint element as a leg ``Joint``: its unit axis,
    limits, effort and velocity (the ANYmal defaults where the URDF gives none)."""
    lim = j.find("limit")
    lim = lim if lim is not None else ET.Element("limit")
    axis_el = j.find("axis")
    axis = _floats(axis_el.get("xyz") if axis_el is not None else "1 0 0", 3)
    return Joint(
        name=j.get("name", ""),
        axis=axis / np.linalg.norm(axis),
        lower=float(lim.get("lower", -np.pi)),
        upper=float(lim.get("upper", np.pi)),
        effort=float(lim.get("effort", C.LEG_EFFORT_NM)),
        velocity=float(lim.get("velocity", C.LEG_VELOCITY_RAD_S)),
        group="leg",
    )


def anymal_bodies(collision: str = "simple") -> list[Body]:
    """ANYmal C as 13 bodies in depth-first order (base, then LF, RF, LH, RH legs).

    Each leg body carries the URDF's frames as sites (e.g. ``LF_FOOT`` in the shank body).
    ``collision``: "simple" (``SIMPLE_COLLISION``, 15 shapes) or "full" (every URDF
    collision shape but the IMU box, 34 shapes).
    """
    if collision not in ("simple", "full"):
        raise ValueError(f"collision must be 'simple' or 'full', got {collision!r}")
    links, joints = _parsed()
    package_dir = anymal_package_dir()
    children: dict[str, list[ET.Element]] = {}
    for j in joints:
        parent = j.find("parent")
        if parent is not None:
            children.setdefault(parent.get("link", ""), []).append(j)

    bodies: list[Body] = []

    def absorb(body: Body, link_name: str, pose_in_body: Pose) -> None:
        """Merge ``link_name`` (at ``pose_in_body``) into ``body``; recurse into children."""
        link = links[link_name]
        body.inertial = body.inertial + _inertial(link).transformed(pose_in_body)
        for g in _geoms(link, package_dir):
            if g.collision and g.name.startswith("imu_link"):
                continue
            if g.collision and collision == "simple" and g.name not in SIMPLE_COLLISION:
                continue
            body.geoms.append(dataclasses.replace(g, pose=pose_in_body @ g.pose))
        body.sites[link_name] = pose_in_body
        for j in children.get(link_name, []):
            child_el = j.find("child")
            assert child_el is not None
            child = child_el.get("link", "")
            pose = pose_in_body @ _origin(j.find("origin"))
            if j.get("type") == "fixed":
                absorb(body, child, pose)
            elif j.get("type") in ("revolute", "continuous"):
                joint = _leg_joint(j)
                new = Body(
                    name=child,
                    parent=body.name,
                    pose=pose,
                    joint=joint,
                    inertial=Inertial.zero(),
                )
                bodies.append(new)
                absorb(new, child, Pose.identity())
            else:  # pragma: no cover - not in this URDF
                raise ValueError(f"unsupported URDF joint type {j.get('type')!r}")

    base = Body(
        name="base", parent=None, pose=Pose.identity(), joint=None, inertial=Inertial.zero()
    )
    bodies.append(base)
    absorb(base, "base", Pose.identity())
    order = [b.joint.name for b in bodies if b.joint is not None]
    if tuple(order) != C.LEG_JOINTS:  # pragma: no cover - URDF changed
        raise RuntimeError(f"unexpected ANYmal joint order {order}, expected {C.LEG_JOINTS}")
    return bodies
