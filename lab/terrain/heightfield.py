"""`HeightField`: a regular height grid laid out exactly like a MuJoCo ``hfield``.

Layout (the same as MuJoCo's ``hfield_data[i * ncol + j]``)::

    heights[i, j]  is the world height z (metres) of the grid vertex at
    x = center_x - size0 + j * dx,   j = 0 .. ncol-1,   dx = 2 * size0 / (ncol - 1)
    y = center_y - size1 + i * dy,   i = 0 .. nrow-1,   dy = 2 * size1 / (nrow - 1)

so row index ``i`` walks along world +y and column index ``j`` along world +x, and
``(size0, size1) = half_extent_xy`` are MuJoCo's ``hfield size[0], size[1]``.

Surface. MuJoCo splits every grid cell into two triangles along the diagonal that joins
vertex ``(i, j)`` to vertex ``(i+1, j+1)`` (low-x/low-y corner to high-x/high-y corner).
This was established with ``mujoco.mj_ray`` against a compiled model (MuJoCo 4.0.0) and is
asserted by ``tests/test_terrain.py``. With the cell-local coordinates
``u = (x - x_j) / dx`` and ``v = (y - y_i) / dy`` in [0, 1] and corner heights
``h00 = H[i, j]``, ``h01 = H[i, j+1]``, ``h10 = H[i+1, j]``, ``h11 = H[i+1, j+1]``::

    u >= v (triangle h00, h01, h11):  z = h00 + u (h01 - h00) + v (h11 - h01)
    u <  v (triangle h00, h10, h11):  z = h00 + v (h10 - h00) + u (h11 - h10)

which is what `HeightField.height_at` evaluates; `HeightField.normal_at` returns the unit
normal ``(-dz/dx, -dz/dy, 1) / norm`` of the same triangle.

MuJoCo storage. ``hfield_data`` holds float32 values in [0, 1]; the surface the geom
presents is ``geom_pos_z + size[2] * data`` (in the geom frame, which `mjcf_geom` keeps
axis-aligned with the world), with a solid base ``size[3]`` deep below ``geom_pos_z``. We
place the geom at ``z = z_min`` and use ``size[2] = z_max - z_min`` (1.0 for a flat grid,
whose data are then all zero), so world heights equal `heights` up to the float32 rounding
of ``data``: at most ``(z_max - z_min) * 2**-24``, i.e. 1.4e-7 m for the tallest tile we
build (2.4 m stairs) and ~1e-8 m in practice.

Only this module knows the MuJoCo layout; generators and `TerrainGrid` hand it plain arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING
from xml.sax.saxutils import quoteattr

import numpy as np

from lab.arrays import Array, as_index, is_tensor, like, namespace, take

if TYPE_CHECKING:  # MuJoCo is imported lazily: `import lab.terrain` stays numpy-only
    from mujoco import MjModel

__all__ = ["HeightField"]

# Geom attributes that `mjcf_geom` sets itself; callers may not override them.
_RESERVED_GEOM_ATTRS = ("name", "type", "hfield", "pos", "quat", "euler", "axisangle", "xyaxes")
# Relative tolerance for "square cells" and for matching a compiled model's hfield size.
_REL_TOL = 1e-9


def _format_attr(value: object) -> str:
    """Formats an MJCF attribute value: sequences become space-separated numbers."""
    if isinstance(value, str):
        return value
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float, np.integer, np.floating)):
        return repr(float(value)) if isinstance(value, (float, np.floating)) else str(value)
    if isinstance(value, (tuple, list, np.ndarray)):
        return " ".join(_format_attr(v) for v in np.asarray(value).ravel().tolist())
    raise TypeError(
        f"MJCF attribute values must be str, bool, numbers or sequences of numbers; "
        f"got {type(value).__name__}"
    )


@dataclass(frozen=True, eq=False)
class HeightField:
    """A world-aligned height grid with MuJoCo's hfield layout and triangulation.

    Attributes:
        heights: (nrow, ncol) world heights z in metres; row ``i`` -> y, column ``j`` -> x.
            Stored as a read-only float64 copy.
        center_xy: (2,) world xy of the grid centre (the hfield geom's ``pos[:2]``).
        half_extent_xy: (2,) MuJoCo ``size[0], size[1]``: the grid spans
            ``center_x +- size0`` along x (``ncol`` vertices) and ``center_y +- size1``
            along y (``nrow`` vertices). Cells must be square (``dx == dy``).
    """

    heights: np.ndarray
    center_xy: tuple[float, float] = (0.0, 0.0)
    half_extent_xy: tuple[float, float] = (1.0, 1.0)

    def __post_init__(self) -> None:
        heights = np.array(self.heights, dtype=np.float64)  # copy: callers keep theirs
        if heights.ndim != 2 or heights.shape[0] < 2 or heights.shape[1] < 2:
            raise ValueError(
                f"heights must be a 2-D array (nrow, ncol) with nrow >= 2 and ncol >= 2; "
                f"got shape {heights.shape}"
            )
        if not np.all(np.isfinite(heights)):
            raise ValueError("heights must be finite (no NaN or inf)")
        heights.flags.writeable = False
        center = tuple(float(c) for c in np.asarray(self.center_xy, dtype=float).ravel())
        half = tuple(float(h) for h in np.asarray(self.half_extent_xy, dtype=float).ravel())
        if len(center) != 2 or not all(math.isfinite(c) for c in center):
            raise ValueError(f"center_xy must be 2 finite numbers; got {self.center_xy!r}")
        if len(half) != 2 or not all(math.isfinite(h) and h > 0 for h in half):
            raise ValueError(
                f"half_extent_xy must be 2 finite numbers > 0; got {self.half_extent_xy!r}"
            )
        nrow, ncol = heights.shape
        dx = 2.0 * half[0] / (ncol - 1)
        dy = 2.0 * half[1] / (nrow - 1)
        if not math.isclose(dx, dy, rel_tol=_REL_TOL):
            raise ValueError(
                f"cells must be square: half_extent_xy={half} with (nrow, ncol)={heights.shape} "
                f"gives dx={dx:.9g} m, dy={dy:.9g} m; use HeightField.from_resolution"
            )
        object.__setattr__(self, "heights", heights)
        object.__setattr__(self, "center_xy", center)
        object.__setattr__(self, "half_extent_xy", half)

    @classmethod
    def from_resolution(
        cls,
        heights: np.ndarray,
        resolution: float,
        center_xy: tuple[float, float] = (0.0, 0.0),
    ) -> HeightField:
        """Builds a grid with vertex spacing ``resolution`` (m) centred at ``center_xy``.

        ``half_extent_xy = ((ncol - 1) * resolution / 2, (nrow - 1) * resolution / 2)``.
        """
        if not (math.isfinite(resolution) and resolution > 0):
            raise ValueError(f"resolution must be a finite number > 0 (m); got {resolution!r}")
        arr = np.asarray(heights)
        if arr.ndim != 2:
            raise ValueError(f"heights must be a 2-D array (nrow, ncol); got shape {arr.shape}")
        nrow, ncol = arr.shape
        half = (0.5 * (ncol - 1) * resolution, 0.5 * (nrow - 1) * resolution)
        return cls(heights=arr, center_xy=center_xy, half_extent_xy=half)

    # ------------------------------------------------------------------ properties
    @property
    def nrow(self) -> int:
        """Number of vertices along y (MuJoCo ``nrow``)."""
        return int(self.heights.shape[0])

    @property
    def ncol(self) -> int:
        """Number of vertices along x (MuJoCo ``ncol``)."""
        return int(self.heights.shape[1])

    @property
    def resolution(self) -> float:
        """Vertex spacing in metres (cells are square: ``dx == dy``)."""
        return 2.0 * self.half_extent_xy[0] / (self.ncol - 1)

    @property
    def z_min(self) -> float:
        """Lowest height in the grid (m); the MuJoCo geom sits at this z."""
        return float(self.heights.min())

    @property
    def z_max(self) -> float:
        """Highest height in the grid (m)."""
        return float(self.heights.max())

    @property
    def elevation_range(self) -> float:
        """MuJoCo ``size[2]``: ``z_max - z_min``, or 1.0 for a flat grid (must be > 0)."""
        span = self.z_max - self.z_min
        return span if span > 0.0 else 1.0

    @property
    def bounds_xy(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """``((x_min, x_max), (y_min, y_max))`` of the grid in world coordinates (m)."""
        (cx, cy), (sx, sy) = self.center_xy, self.half_extent_xy
        return (cx - sx, cx + sx), (cy - sy, cy + sy)

    # ------------------------------------------------------------------ lookup
    def _locate(self, xy: Array) -> tuple[Array, Array, Array, Array, Array, Array]:
        """Cell indices, cell-local coords and clamp masks for world points (..., 2).

        Returns ``(i0, j0, u, v, clamped_x, clamped_y)`` with ``i0`` in [0, nrow-2],
        ``j0`` in [0, ncol-2], ``u, v`` in [0, 1].
        """
        if not is_tensor(xy):
            xy = np.asarray(xy, dtype=np.float64)
        if xy.ndim == 0 or xy.shape[-1] != 2:
            raise ValueError(f"xy must have shape (..., 2) (world x, y in m); got {xy.shape}")
        xp = namespace(xy)
        res = self.resolution
        (cx, cy), (sx, sy) = self.center_xy, self.half_extent_xy
        # Continuous grid coordinates (column, row), clamped to the border.
        gx_raw = (xy[..., 0] - (cx - sx)) / res
        gy_raw = (xy[..., 1] - (cy - sy)) / res
        gx = xp.clip(gx_raw, 0.0, self.ncol - 1)
        gy = xp.clip(gy_raw, 0.0, self.nrow - 1)
        j0 = xp.clip(as_index(xp.floor(gx)), None, self.ncol - 2)
        i0 = xp.clip(as_index(xp.floor(gy)), None, self.nrow - 2)
        u = gx - j0
        v = gy - i0
        clamped_x = (gx_raw < 0.0) | (gx_raw > self.ncol - 1)
        clamped_y = (gy_raw < 0.0) | (gy_raw > self.nrow - 1)
        return i0, j0, u, v, clamped_x, clamped_y

    def _flat(self, ref: Array) -> Array:
        """The heights, flattened (flat indices are cheaper than 2-D ones), as a view for
        numpy and, for a tensor ``ref``, as a tensor on its device (made once per device
        and dtype)."""
        if not is_tensor(ref):
            return self.heights.reshape(-1)
        cache: dict = self.__dict__.setdefault("_tensors", {})
        key = (ref.device, ref.dtype)
        if key not in cache:
            cache[key] = like(ref, self.heights.reshape(-1))
        return cache[key]

    def _corners(self, i0: Array, j0: Array, ref: Array) -> tuple[Array, Array, Array, Array]:
        flat = self._flat(ref)
        k = i0 * self.ncol + j0
        return (
            take(flat, k),
            take(flat, k + 1),
            take(flat, k + self.ncol),
            take(flat, k + self.ncol + 1),
        )

    def height_at(self, xy: Array) -> Array:
        """World height z (m) of the MuJoCo hfield surface at world points ``xy``.

        Args:
            xy: (..., 2) world x, y in metres; any leading shape.

        Returns:
            (...) heights, piecewise linear on MuJoCo's triangles (module docstring).
            Points outside the grid are clamped to the nearest border point, i.e. the
            border heights extend outward as a flat skirt (MuJoCo itself has no surface
            there: a ray outside the grid misses).
        """
        i0, j0, u, v, _, _ = self._locate(xy)
        xp = namespace(u)
        # Both triangles share the diagonal h00-h11; the third vertex is h01 (u >= v) or
        # h10 (u < v). With a = max(u, v), b = min(u, v) the two formulas of the module
        # docstring become one: z = h00 + (a - b)(h_mid - h00) + b (h11 - h00).
        flat = self._flat(u)
        k = i0 * self.ncol + j0
        lower = u >= v
        h00 = take(flat, k)
        h_mid = take(flat, k + xp.where(lower, 1, self.ncol))
        h11 = take(flat, k + (self.ncol + 1))
        a = xp.maximum(u, v)
        b = xp.minimum(u, v)
        return h00 + (a - b) * (h_mid - h00) + b * (h11 - h00)

    def normal_at(self, xy: Array) -> Array:
        """Unit upward surface normal (world frame) at world points ``xy``.

        Args:
            xy: (..., 2) world x, y in metres.

        Returns:
            (..., 3) ``(-dz/dx, -dz/dy, 1) / norm`` of the triangle `height_at` uses. On a
            triangle edge the ``u >= v`` triangle (or the cell with the lower index) wins.
            Outside the grid the slope along each clamped axis is zero, consistent with the
            flat skirt of `height_at`.
        """
        i0, j0, u, v, clamped_x, clamped_y = self._locate(xy)
        xp = namespace(u)
        h00, h01, h10, h11 = self._corners(i0, j0, u)
        res = self.resolution
        lower = u >= v
        dzdx = xp.where(lower, h01 - h00, h11 - h10) / res
        dzdy = xp.where(lower, h11 - h01, h10 - h00) / res
        dzdx = xp.where(clamped_x, 0.0, dzdx)
        dzdy = xp.where(clamped_y, 0.0, dzdy)
        n = xp.stack([-dzdx, -dzdy, xp.ones_like(dzdx)], axis=-1)
        return n / xp.linalg.norm(n, axis=-1, keepdims=True)

    # ------------------------------------------------------------------ MuJoCo
    def mujoco_data(self) -> np.ndarray:
        """(nrow * ncol,) float32 ``hfield_data``: ``(heights - z_min) / size[2]`` in [0, 1]."""
        data = (self.heights - self.z_min) / self.elevation_range
        return np.clip(data, 0.0, 1.0).astype(np.float32).ravel()

    def mujoco_heights(self) -> np.ndarray:
        """(nrow, ncol) heights MuJoCo presents after the float32 round trip of the data."""
        data = self.mujoco_data().astype(np.float64).reshape(self.heights.shape)
        return self.z_min + self.elevation_range * data

    def mjcf_asset(
        self, name: str, base_depth: float = 1.0, include_elevation: bool = False
    ) -> str:
        """The ``<hfield>`` asset element for this grid.

        Args:
            name: hfield asset name.
            base_depth: MuJoCo ``size[3]``, depth (m) of the solid base below ``z_min``.
            include_elevation: embed the data as the ``elevation`` attribute (fine for
                small grids; MJCF lists rows top (+y) first and MuJoCo renormalises to
                [0, 1], so we flip rows). Otherwise the data start at zero and must be
                filled with `write_to_model` after compiling.

        Returns:
            e.g. ``<hfield name="terrain" nrow="161" ncol="161" size="4.0 4.0 0.12 1.0"/>``.
        """
        if not (math.isfinite(base_depth) and base_depth > 0):
            raise ValueError(f"base_depth must be a finite number > 0 (m); got {base_depth!r}")
        size = (*self.half_extent_xy, self.elevation_range, float(base_depth))
        attrs = (
            f'name={quoteattr(name)} nrow="{self.nrow}" ncol="{self.ncol}" '
            f'size="{_format_attr(size)}"'
        )
        if include_elevation:
            data = self.mujoco_data().reshape(self.heights.shape)[::-1]
            attrs += f' elevation="{" ".join(repr(float(d)) for d in data.ravel())}"'
        return f"<hfield {attrs}/>"

    def geom_pos(self) -> tuple[float, float, float]:
        """World position of the hfield geom: ``(center_x, center_y, z_min)``."""
        return (self.center_xy[0], self.center_xy[1], self.z_min)

    def mjcf_geom(self, name: str, hfield: str | None = None, **attrs: object) -> str:
        """The world-aligned ``<geom type="hfield">`` element placing this grid.

        Args:
            name: geom name; also the hfield asset name unless ``hfield`` is given.
            hfield: hfield asset name, if different from ``name``.
            **attrs: extra geom attributes, e.g. ``friction=(1.0, 0.005, 0.0001)``,
                ``rgba="0.5 0.5 0.5 1"``, ``conaffinity=1``. Sequences are space-joined.
                Attributes fixing the placement (name, type, hfield, pos and any
                orientation) are reserved.
        """
        reserved = sorted(set(attrs) & set(_RESERVED_GEOM_ATTRS))
        if reserved:
            raise ValueError(
                f"mjcf_geom sets {reserved} itself; extra attributes may not include any of "
                f"{list(_RESERVED_GEOM_ATTRS)}"
            )
        parts = [
            f"name={quoteattr(name)}",
            'type="hfield"',
            f"hfield={quoteattr(hfield or name)}",
            f'pos="{_format_attr(self.geom_pos())}"',
        ]
        parts += [f"{key}={quoteattr(_format_attr(value))}" for key, value in attrs.items()]
        return f"<geom {' '.join(parts)}/>"

    def write_to_model(self, model: MjModel, name: str) -> None:
        """Fills ``model.hfield_data`` of hfield ``name`` with this grid (in place).

        The model must have been compiled from `mjcf_asset` / `mjcf_geom` of a grid with the
        same shape, extent and z range: ``nrow, ncol, size[0:3]`` are checked, and so is the
        position of any world-body geom using the hfield. If the model is being rendered,
        re-upload afterwards with ``mujoco.mjr_uploadHField`` (or the viewer's equivalent).
        """
        import mujoco

        hid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_HFIELD, name)
        if hid < 0:
            names = [
                mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_HFIELD, k)
                for k in range(model.nhfield)
            ]
            raise ValueError(f"model has no hfield named {name!r}; hfields: {names}")
        shape = (int(model.hfield_nrow[hid]), int(model.hfield_ncol[hid]))
        if shape != self.heights.shape:
            raise ValueError(
                f"hfield {name!r} has (nrow, ncol)={shape}, this grid has {self.heights.shape}"
            )
        expected = np.array([*self.half_extent_xy, self.elevation_range])
        size = np.asarray(model.hfield_size[hid, :3], dtype=np.float64)
        if not np.allclose(size, expected, rtol=_REL_TOL, atol=0.0):
            raise ValueError(
                f"hfield {name!r} has size[0:3]={size.tolist()}, this grid needs "
                f"{expected.tolist()}; build the asset with mjcf_asset"
            )
        geom_ids = np.flatnonzero(
            (model.geom_type == mujoco.mjtGeom.mjGEOM_HFIELD)
            & (model.geom_dataid == hid)
            & (model.geom_bodyid == 0)
        )
        for gid in geom_ids:
            pos = np.asarray(model.geom_pos[gid], dtype=np.float64)
            if not np.allclose(pos, self.geom_pos(), rtol=0.0, atol=1e-12):
                raise ValueError(
                    f"geom {gid} using hfield {name!r} sits at pos={pos.tolist()}, this grid "
                    f"needs pos={list(self.geom_pos())}; build the geom with mjcf_geom"
                )
        start = int(model.hfield_adr[hid])
        model.hfield_data[start : start + self.nrow * self.ncol] = self.mujoco_data()

    def mjcf_model(self, name: str = "terrain", base_depth: float = 1.0) -> str:
        """A minimal standalone MJCF model holding only this terrain (for tests, viewers)."""
        return (
            f"<mujoco><asset>{self.mjcf_asset(name, base_depth=base_depth)}</asset>"
            f"<worldbody>{self.mjcf_geom(name)}</worldbody></mujoco>"
        )

    def to_mujoco(self, name: str = "terrain", base_depth: float = 1.0) -> MjModel:
        """Compiles `mjcf_model` and fills its data: a ready-to-use terrain-only model."""
        import mujoco

        model = mujoco.MjModel.from_xml_string(self.mjcf_model(name, base_depth=base_depth))
        self.write_to_model(model, name)
        return model

    def __repr__(self) -> str:
        return (
            f"HeightField(shape={self.heights.shape}, resolution={self.resolution:.4g}, "
            f"center_xy={self.center_xy}, half_extent_xy={self.half_extent_xy}, "
            f"z=[{self.z_min:.4g}, {self.z_max:.4g}])"
        )
