"""Terrain tile generators: ``f(rng, difficulty, size_xy, resolution) -> heights``.

Every generator returns a (ny, nx) float64 array of world heights in metres laid out like
`HeightField.heights` (row -> y, column -> x) with vertices on both tile edges:
``nx = size_x / resolution + 1``, ``ny = size_y / resolution + 1``, so a tile spans exactly
``size_xy`` and `TerrainGrid` can butt tiles edge to edge. Each tile has a flat spawn pad
(`SPAWN_PAD_SIZE` square, centred) and, except for stairs, sits at height 0 around it.

Difficulty ``d`` in [0, 1] scales the obstacles linearly (with one seed, the random layout
is the same at every ``d``; only the magnitude changes, so harder is never easier):

=========  ===============================================================================
kind       terrain at difficulty d
=========  ===============================================================================
flat       zeros
rough      uniform noise on a 0.25 m lattice, bilinearly interpolated (legged_gym's
           "random uniform terrain"); peak-to-peak ``0.02 + 0.10 d`` m
steps      random square blocks, side 0.2-0.6 m, heights up to ``0.05 + 0.15 d`` m
stairs     pyramid stairs rising from the tile edge (z = 0) to the spawn pad on top; step
           height ``0.05 + 0.15 d`` m, step depth 0.3 m; deterministic (ignores ``rng``)
=========  ===============================================================================

Randomness comes only from the ``rng`` argument; `make_tile` seeds one from an int.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

__all__ = [
    "DEFAULT_RESOLUTION",
    "DEFAULT_TILE_SIZE",
    "SPAWN_PAD_SIZE",
    "TERRAIN_KINDS",
    "TerrainGenerator",
    "flat",
    "make_tile",
    "rough",
    "stairs",
    "steps",
    "tile_shape",
]

DEFAULT_TILE_SIZE: tuple[float, float] = (8.0, 8.0)
"""Tile edge lengths (x, y) in metres."""
DEFAULT_RESOLUTION: float = 0.05
"""Vertex spacing in metres (legged_gym uses 0.1; ANYmal's feet are ~0.06 m across)."""
SPAWN_PAD_SIZE: float = 1.0
"""Edge length (m) of the flat square spawn pad at every tile centre."""

# rough
_ROUGH_P2P_MIN, _ROUGH_P2P_MAX = 0.02, 0.12  # peak-to-peak (m) at difficulty 0 / 1
_ROUGH_LATTICE = 0.25  # spacing (m) of the coarse noise lattice
_ROUGH_BLEND = 0.3  # width (m) of the ramp from the pad into full noise
# steps
_BLOCK_SIDE_MIN, _BLOCK_SIDE_MAX = 0.2, 0.6  # block edge length (m)
_BLOCK_COVERAGE = 0.6  # summed block area / tile area (blocks overlap, later ones on top)
_BLOCK_H_MIN, _BLOCK_H_MAX = 0.05, 0.20  # largest block height (m) at difficulty 0 / 1
# stairs
_STEP_H_MIN, _STEP_H_MAX = 0.05, 0.20  # step height (m) at difficulty 0 / 1
_STEP_DEPTH = 0.3  # tread depth (m)

_GRID_TOL = 1e-6  # how close size / resolution must be to an integer


class TerrainGenerator(Protocol):
    """``(rng, difficulty, size_xy, resolution) -> (ny, nx)`` tile heights in metres."""

    def __call__(
        self,
        rng: np.random.Generator,
        difficulty: float,
        size_xy: tuple[float, float] = ...,
        resolution: float = ...,
    ) -> np.ndarray: ...


def _lerp(lo: float, hi: float, difficulty: float) -> float:
    return lo + (hi - lo) * difficulty


def _check_difficulty(difficulty: float) -> float:
    try:
        d = float(difficulty)
    except (TypeError, ValueError):
        raise ValueError(f"difficulty must be a number in [0, 1]; got {difficulty!r}") from None
    if not (0.0 <= d <= 1.0):  # also rejects NaN
        raise ValueError(f"difficulty must be in [0, 1]; got {difficulty!r}")
    return d


def tile_shape(
    size_xy: tuple[float, float] = DEFAULT_TILE_SIZE, resolution: float = DEFAULT_RESOLUTION
) -> tuple[int, int]:
    """(ny, nx) vertex counts of a tile; validates ``size_xy`` and ``resolution``.

    ``nx = size_x / resolution + 1`` and likewise for y; each size must be a whole multiple
    of the resolution so that tile edges fall on vertices.
    """
    try:
        res = float(resolution)
    except (TypeError, ValueError):
        raise ValueError(f"resolution must be a number > 0 (m); got {resolution!r}") from None
    if not (math.isfinite(res) and res > 0):
        raise ValueError(f"resolution must be a finite number > 0 (m); got {resolution!r}")
    try:
        sx, sy = (float(s) for s in size_xy)
    except (TypeError, ValueError):
        raise ValueError(f"size_xy must be two numbers (x, y) in m; got {size_xy!r}") from None
    counts = []
    for axis, size in (("x", sx), ("y", sy)):
        cells = size / res
        if not (math.isfinite(size) and size > 0) or abs(cells - round(cells)) > _GRID_TOL:
            raise ValueError(
                f"size_xy[{axis}]={size!r} m must be > 0 and a whole multiple of "
                f"resolution={res!r} m"
            )
        if round(cells) < 2:
            raise ValueError(f"size_xy[{axis}]={size!r} m must span at least 2 cells of {res} m")
        counts.append(round(cells) + 1)
    return counts[1], counts[0]


def _local_coords(shape: tuple[int, int], resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """Tile-centred vertex coordinates: x of shape (1, nx) and y of shape (ny, 1), in m."""
    ny, nx = shape
    x = (np.arange(nx) - 0.5 * (nx - 1)) * resolution
    y = (np.arange(ny) - 0.5 * (ny - 1)) * resolution
    return x[None, :], y[:, None]


def _pad_distance(shape: tuple[int, int], resolution: float) -> np.ndarray:
    """(ny, nx) Chebyshev distance (m) from the spawn pad's edge; <= 0 on the pad."""
    x, y = _local_coords(shape, resolution)
    half_pad = 0.5 * SPAWN_PAD_SIZE
    # The epsilon keeps vertices exactly on the pad edge on the pad despite rounding.
    return np.maximum(np.abs(x), np.abs(y)) - half_pad - 1e-9


def flat(
    rng: np.random.Generator,
    difficulty: float,
    size_xy: tuple[float, float] = DEFAULT_TILE_SIZE,
    resolution: float = DEFAULT_RESOLUTION,
) -> np.ndarray:
    """Flat ground at z = 0 (``rng`` and ``difficulty`` are validated, otherwise unused)."""
    del rng
    _check_difficulty(difficulty)
    return np.zeros(tile_shape(size_xy, resolution))


def rough(
    rng: np.random.Generator,
    difficulty: float,
    size_xy: tuple[float, float] = DEFAULT_TILE_SIZE,
    resolution: float = DEFAULT_RESOLUTION,
) -> np.ndarray:
    """Smooth random bumps: lattice noise, bilinear upsampling, flat pad in the middle.

    ``z = p2p(d) * (n - 1/2) * w``, where ``n`` in [0, 1] is uniform noise drawn on a
    0.25 m lattice and bilinearly interpolated to the vertices, ``p2p(d) = 0.02 + 0.10 d``
    m, and ``w`` ramps from 0 at the pad edge to 1 at 0.3 m from it.
    """
    d = _check_difficulty(difficulty)
    shape = tile_shape(size_xy, resolution)
    x, y = _local_coords(shape, resolution)
    # Lattice covering the tile; vertex coords in lattice units from its first node.
    sx, sy = (float(s) for s in size_xy)
    nlx = math.ceil(sx / _ROUGH_LATTICE) + 1
    nly = math.ceil(sy / _ROUGH_LATTICE) + 1
    noise = rng.uniform(0.0, 1.0, size=(nly, nlx))
    gx = np.broadcast_to((x + 0.5 * sx) / _ROUGH_LATTICE, shape)
    gy = np.broadcast_to((y + 0.5 * sy) / _ROUGH_LATTICE, shape)
    j0 = np.minimum(np.floor(gx).astype(np.intp), nlx - 2)
    i0 = np.minimum(np.floor(gy).astype(np.intp), nly - 2)
    u, v = gx - j0, gy - i0
    smooth = (
        noise[i0, j0] * (1 - u) * (1 - v)
        + noise[i0, j0 + 1] * u * (1 - v)
        + noise[i0 + 1, j0] * (1 - u) * v
        + noise[i0 + 1, j0 + 1] * u * v
    )
    weight = np.clip(_pad_distance(shape, resolution) / _ROUGH_BLEND, 0.0, 1.0)
    p2p = _lerp(_ROUGH_P2P_MIN, _ROUGH_P2P_MAX, d)
    return p2p * (smooth - 0.5) * weight


def steps(
    rng: np.random.Generator,
    difficulty: float,
    size_xy: tuple[float, float] = DEFAULT_TILE_SIZE,
    resolution: float = DEFAULT_RESOLUTION,
) -> np.ndarray:
    """Random square blocks ("bricks") on flat ground; the spawn pad is kept clear.

    Blocks of side 0.2-0.6 m (snapped to whole cells) are dropped at random positions until
    their summed area is 0.6 of the tile; a later block overwrites an earlier one where they
    overlap. Heights are ``h_max(d) * s`` with ``s`` uniform in [0.2, 1] and
    ``h_max(d) = 0.05 + 0.15 d`` m.
    """
    d = _check_difficulty(difficulty)
    shape = tile_shape(size_xy, resolution)
    ny, nx = shape
    side_min = max(1, round(_BLOCK_SIDE_MIN / resolution))
    side_max = max(side_min, round(_BLOCK_SIDE_MAX / resolution))
    mean_area = (0.5 * (side_min + side_max)) ** 2
    num_blocks = max(1, round(_BLOCK_COVERAGE * (nx - 1) * (ny - 1) / mean_area))
    sides = rng.integers(side_min, side_max + 1, size=num_blocks)
    col0 = rng.integers(0, nx, size=num_blocks)
    row0 = rng.integers(0, ny, size=num_blocks)
    scale = rng.uniform(0.2, 1.0, size=num_blocks)
    h_max = _lerp(_BLOCK_H_MIN, _BLOCK_H_MAX, d)
    heights = np.zeros(shape)
    for side, r, c, s in zip(sides, row0, col0, scale, strict=True):
        # A block covers side x side cells, i.e. (side + 1)^2 vertices.
        heights[r : r + side + 1, c : c + side + 1] = h_max * s
    heights[_pad_distance(shape, resolution) <= 0.0] = 0.0
    return heights


def stairs(
    rng: np.random.Generator,
    difficulty: float,
    size_xy: tuple[float, float] = DEFAULT_TILE_SIZE,
    resolution: float = DEFAULT_RESOLUTION,
) -> np.ndarray:
    """Pyramid stairs: square rings climbing from the tile edge to the spawn pad on top.

    With ``k(p) = ceil(dist(p, pad) / 0.3 m)`` the number of step edges between vertex ``p``
    and the pad (0 on the pad) and ``K = k`` at the middle of the shorter tile edge,
    ``z = h(d) * max(K - k, 0)`` with ``h(d) = 0.05 + 0.15 d`` m. So the tile edge is at 0 and
    the pad at ``K h(d)`` (K = 12 on an 8 m tile: 0.6 m at d = 0, 2.4 m at d = 1). The
    ``rng`` is not used: stairs are fully determined by ``difficulty``.
    """
    del rng
    d = _check_difficulty(difficulty)
    shape = tile_shape(size_xy, resolution)
    dist = _pad_distance(shape, resolution)
    # Snap the tread depth to whole cells so every riser is exactly one cell wide.
    depth = max(1, round(_STEP_DEPTH / resolution)) * resolution
    level = np.ceil(np.maximum(dist, 0.0) / depth - 1e-6)
    half_short = 0.5 * min(float(s) for s in size_xy)
    top = math.ceil(max(half_short - 0.5 * SPAWN_PAD_SIZE, 0.0) / depth - 1e-6)
    return _lerp(_STEP_H_MIN, _STEP_H_MAX, d) * np.maximum(top - level, 0.0)


TERRAIN_KINDS: dict[str, TerrainGenerator] = {
    "flat": flat,
    "rough": rough,
    "steps": steps,
    "stairs": stairs,
}
"""Registry of tile generators by name."""


def make_tile(
    kind: str,
    seed: int | np.random.SeedSequence,
    difficulty: float,
    size_xy: tuple[float, float] = DEFAULT_TILE_SIZE,
    resolution: float = DEFAULT_RESOLUTION,
) -> np.ndarray:
    """Generates one (ny, nx) tile of ``kind`` with a generator seeded from ``seed``.

    Raises:
        ValueError: unknown ``kind`` (the message lists `TERRAIN_KINDS`), a negative seed,
            or an invalid difficulty / size / resolution.
    """
    try:
        generator = TERRAIN_KINDS[kind]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown terrain kind {kind!r}; valid kinds: {sorted(TERRAIN_KINDS)}"
        ) from None
    if not isinstance(seed, np.random.SeedSequence):
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be an int >= 0 or a SeedSequence; got {seed!r}")
    rng = np.random.default_rng(seed)
    return generator(rng, difficulty, size_xy=size_xy, resolution=resolution)
