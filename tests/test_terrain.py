"""Tests for lab.terrain: MuJoCo-exact height lookup, seeded generators, grid and scenes.

The key check casts vertical rays with ``mujoco.mj_ray`` at a compiled hfield and compares
the hit height with `HeightField.height_at`. MuJoCo stores ``hfield_data`` as float32, so
the surface it sees differs from ``heights`` by up to ``(z_max - z_min) * 2**-24`` (~1e-7 m
here); against the float32 round-tripped heights (`HeightField.mujoco_heights`) the lookup
agrees to ~1e-14 m.
"""

from __future__ import annotations

from pathlib import Path

# Compiled bindings without stubs: import from the extension modules so pyright sees names.
import mujoco
import numpy as np
import pytest

from lab.terrain import (
    SCENES_DIR,
    SPAWN_PAD_SIZE,
    TERRAIN_KINDS,
    HeightField,
    Scene,
    TerrainGrid,
    available_scenes,
    load_scene,
    make_tile,
    tile_shape,
)

RAY_TOP = 10.0  # m; start height of the vertical rays, above every terrain here


def cast_down(
    model: mujoco.MjModel, data: mujoco.MjData, xy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Hit heights (N,) and unit normals (N, 3) of vertical rays at world points xy (N, 2)."""
    z = np.empty(len(xy))
    normals = np.empty((len(xy), 3))
    geomid = np.zeros(1, np.int32)
    normal = np.zeros(3)
    down = np.array([0.0, 0.0, -1.0])
    for k, (x, y) in enumerate(xy):
        dist = mujoco.mj_ray(
            model, data, np.array([x, y, RAY_TOP]), down, None, 1, -1, geomid, normal
        )
        assert dist >= 0.0, f"ray at ({x}, {y}) missed the terrain"
        z[k] = RAY_TOP - dist
        normals[k] = normal
    return z, normals


def sample_points(hf: HeightField, rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 2) world xy on the grid: 1/4 uniform, 1/4 on grid lines, 1/4 on cell diagonals,
    1/4 on vertices (corners and edge vertices of the grid included).

    Grid lines are interior ones only: exactly on the grid's outer boundary lines (between
    vertices), ``mujoco.mj_ray`` grazes the hfield's side faces and sometimes reports ``z_min``
    instead of the surface (a MuJoCo artefact on a set of measure zero; 1e-9 m inside the
    boundary it agrees again, see `test_outer_boundary_just_inside`).
    """
    m = n // 4
    res = hf.resolution
    (x0, x1), (y0, y1) = hf.bounds_xy
    uniform = np.c_[rng.uniform(x0, x1, m), rng.uniform(y0, y1, m)]
    # Interior vertical and horizontal grid lines.
    j = rng.integers(1, hf.ncol - 1, m)
    i = rng.integers(1, hf.nrow - 1, m)
    on_x_line = np.c_[x0 + j[: m // 2] * res, rng.uniform(y0, y1, m // 2)]
    on_y_line = np.c_[rng.uniform(x0, x1, m - m // 2), y0 + i[m // 2 :] * res]
    # Cell diagonals from (i, j) to (i+1, j+1): u == v.
    jc = rng.integers(0, hf.ncol - 1, m)
    ic = rng.integers(0, hf.nrow - 1, m)
    t = rng.uniform(0.0, 1.0, m)
    diagonal = np.c_[x0 + (jc + t) * res, y0 + (ic + t) * res]
    vertices = np.c_[
        x0 + rng.integers(0, hf.ncol, n - 3 * m) * res,
        y0 + rng.integers(0, hf.nrow, n - 3 * m) * res,
    ]
    return np.concatenate([uniform, on_x_line, on_y_line, diagonal, vertices])


def other_diagonal_height(hf: HeightField, xy: np.ndarray) -> np.ndarray:
    """Heights if cells were split along the other diagonal, (i, j+1)-(i+1, j)."""
    res = hf.resolution
    (x0, _), (y0, _) = hf.bounds_xy
    gx = np.clip((xy[:, 0] - x0) / res, 0, hf.ncol - 1)
    gy = np.clip((xy[:, 1] - y0) / res, 0, hf.nrow - 1)
    j = np.minimum(np.floor(gx).astype(int), hf.ncol - 2)
    i = np.minimum(np.floor(gy).astype(int), hf.nrow - 2)
    u, v = gx - j, gy - i
    h = hf.heights
    h00, h01, h10, h11 = h[i, j], h[i, j + 1], h[i + 1, j], h[i + 1, j + 1]
    low = h00 + u * (h01 - h00) + v * (h10 - h00)
    high = h11 + (1 - u) * (h10 - h11) + (1 - v) * (h01 - h11)
    return np.where(u + v <= 1, low, high)


# ---------------------------------------------------------------------- MuJoCo agreement
@pytest.mark.parametrize("kind", sorted(TERRAIN_KINDS))
def test_height_at_matches_mujoco_ray_cast(kind: str) -> None:
    # A non-square tile off the origin catches x/y swaps and centring errors.
    heights = make_tile(kind, seed=3, difficulty=0.8, size_xy=(6.0, 4.0), resolution=0.05)
    hf = HeightField.from_resolution(heights, 0.05, center_xy=(1.3, -0.7))
    assert hf.heights.shape == (81, 121)
    model = hf.to_mujoco("terrain")
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)

    xy = sample_points(hf, np.random.default_rng(7), 2000)
    z_ray, normal_ray = cast_down(model, data, xy)

    exact = HeightField.from_resolution(hf.mujoco_heights(), 0.05, center_xy=(1.3, -0.7))
    np.testing.assert_allclose(exact.height_at(xy), z_ray, rtol=0, atol=1e-9)
    np.testing.assert_allclose(hf.height_at(xy), z_ray, rtol=0, atol=1e-6)
    float32_bound = (hf.z_max - hf.z_min) * 2.0**-24 + 1e-12
    assert np.max(np.abs(hf.height_at(xy) - z_ray)) <= float32_bound

    # Normals: only where the triangle is unambiguous (off edges and diagonals).
    res = hf.resolution
    (x0, _), (y0, _) = hf.bounds_xy
    u = np.mod((xy[:, 0] - x0) / res, 1.0)
    v = np.mod((xy[:, 1] - y0) / res, 1.0)
    inside = (np.minimum.reduce([u, 1 - u, v, 1 - v]) > 1e-6) & (np.abs(u - v) > 1e-6)
    assert inside.sum() > 400
    np.testing.assert_allclose(hf.normal_at(xy[inside]), normal_ray[inside], rtol=0, atol=1e-6)

    if kind != "flat":
        # The test can tell the diagonals apart: the other split misses by millimetres.
        assert np.max(np.abs(other_diagonal_height(hf, xy) - z_ray)) > 1e-3


def test_outer_boundary_just_inside() -> None:
    heights = make_tile("rough", seed=3, difficulty=1.0, size_xy=(3.0, 2.0), resolution=0.05)
    hf = HeightField.from_resolution(heights, 0.05, center_xy=(0.2, 0.1))
    model = hf.to_mujoco()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    (x0, x1), (y0, y1) = hf.bounds_xy
    t = np.random.default_rng(1).uniform(0.0, 1.0, 100)
    inset = 1e-9
    xy = np.concatenate(
        [
            np.c_[np.full_like(t, x0 + inset), y0 + t * (y1 - y0)],
            np.c_[np.full_like(t, x1 - inset), y0 + t * (y1 - y0)],
            np.c_[x0 + t * (x1 - x0), np.full_like(t, y0 + inset)],
            np.c_[x0 + t * (x1 - x0), np.full_like(t, y1 - inset)],
        ]
    )
    z_ray, _ = cast_down(model, data, xy)
    np.testing.assert_allclose(hf.height_at(xy), z_ray, rtol=0, atol=1e-6)


def test_single_cell_triangulation_is_the_low_high_diagonal() -> None:
    # One raised corner at (i, j) = (0, 0): on the diagonal (0,0)-(1,1) the height falls
    # linearly to 0; across it (other diagonal) it would be 1 - u - v.
    hf = HeightField(np.array([[1.0, 0.0], [0.0, 0.0]]), half_extent_xy=(0.5, 0.5))
    model = hf.to_mujoco()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    xy = np.array([[-0.25, -0.25], [0.0, -0.25], [-0.25, 0.0], [0.25, 0.25]])
    z_ray, _ = cast_down(model, data, xy)
    np.testing.assert_allclose(z_ray, [0.75, 0.5, 0.5, 0.25], atol=1e-7)
    np.testing.assert_allclose(hf.height_at(xy), z_ray, atol=1e-12)


def test_mjcf_elevation_attribute_matches_write_to_model() -> None:
    heights = np.random.default_rng(0).uniform(-0.2, 0.3, size=(5, 7))
    hf = HeightField.from_resolution(heights, 0.1, center_xy=(0.5, 0.25))
    embedded = mujoco.MjModel.from_xml_string(
        f"<mujoco><asset>{hf.mjcf_asset('t', include_elevation=True)}</asset>"
        f"<worldbody>{hf.mjcf_geom('t')}</worldbody></mujoco>"
    )
    written = hf.to_mujoco("t")
    np.testing.assert_allclose(embedded.hfield_data, written.hfield_data, atol=1e-7)
    np.testing.assert_allclose(written.hfield_size[0], [0.3, 0.2, np.ptp(heights), 1.0], atol=1e-12)
    np.testing.assert_allclose(written.geom_pos[0], [0.5, 0.25, heights.min()], atol=1e-12)


def test_mjcf_snippets() -> None:
    hf = HeightField.from_resolution(np.array([[0.0, 0.1], [0.2, 0.4]]), 1.0, (2.0, 3.0))
    assert hf.mjcf_asset("ground", base_depth=0.5) == (
        '<hfield name="ground" nrow="2" ncol="2" size="0.5 0.5 0.4 0.5"/>'
    )
    assert hf.mjcf_geom("ground", friction=(1.0, 0.005, 0.0001), conaffinity=1) == (
        '<geom name="ground" type="hfield" hfield="ground" pos="2.0 3.0 0.0" '
        'friction="1.0 0.005 0.0001" conaffinity="1"/>'
    )
    with pytest.raises(ValueError, match=r"extra attributes may not include.*'pos'"):
        hf.mjcf_geom("ground", pos="0 0 0")


def test_flat_heightfield_uses_unit_elevation_range() -> None:
    hf = HeightField.from_resolution(np.full((3, 4), 0.25), 0.5)
    assert hf.elevation_range == 1.0
    model = hf.to_mujoco()
    assert np.all(model.hfield_data == 0.0)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    z, _ = cast_down(model, data, np.array([[0.1, -0.2], [0.7, 0.4]]))
    np.testing.assert_allclose(z, 0.25, atol=1e-12)


def test_write_to_model_rejects_mismatches() -> None:
    hf = HeightField.from_resolution(np.arange(12.0).reshape(3, 4) * 0.01, 0.1)
    model = hf.to_mujoco("terrain")
    with pytest.raises(ValueError, match=r"no hfield named 'ground'; hfields: \['terrain'\]"):
        hf.write_to_model(model, "ground")
    other_shape = HeightField.from_resolution(np.zeros((4, 3)), 0.1)
    with pytest.raises(ValueError, match=r"\(nrow, ncol\)=\(3, 4\)"):
        other_shape.write_to_model(model, "terrain")
    taller = HeightField.from_resolution(hf.heights * 2.0, 0.1)
    with pytest.raises(ValueError, match="build the asset with mjcf_asset"):
        taller.write_to_model(model, "terrain")
    shifted = HeightField.from_resolution(hf.heights, 0.1, center_xy=(1.0, 0.0))
    with pytest.raises(ValueError, match="build the geom with mjcf_geom"):
        shifted.write_to_model(model, "terrain")


# ---------------------------------------------------------------------- lookup numerics
def test_normal_at_matches_finite_difference_of_height_at() -> None:
    heights = make_tile("rough", seed=1, difficulty=1.0, size_xy=(2.0, 3.0), resolution=0.1)
    hf = HeightField.from_resolution(heights, 0.1, center_xy=(-0.4, 0.9))
    rng = np.random.default_rng(2)
    (x0, x1), (y0, y1) = hf.bounds_xy
    xy = np.c_[rng.uniform(x0, x1, 3000), rng.uniform(y0, y1, 3000)]
    u = np.mod((xy[:, 0] - x0) / hf.resolution, 1.0)
    v = np.mod((xy[:, 1] - y0) / hf.resolution, 1.0)
    eps = 1e-5  # m; keep the stencil inside one triangle
    margin = 2 * eps / hf.resolution
    ok = (np.minimum.reduce([u, 1 - u, v, 1 - v]) > margin) & (np.abs(u - v) > 2 * margin)
    xy = xy[ok]
    ex, ey = np.array([eps, 0.0]), np.array([0.0, eps])
    dzdx = (hf.height_at(xy + ex) - hf.height_at(xy - ex)) / (2 * eps)
    dzdy = (hf.height_at(xy + ey) - hf.height_at(xy - ey)) / (2 * eps)
    n_fd = np.stack([-dzdx, -dzdy, np.ones_like(dzdx)], axis=-1)
    n_fd /= np.linalg.norm(n_fd, axis=-1, keepdims=True)
    np.testing.assert_allclose(hf.normal_at(xy), n_fd, atol=1e-8)
    np.testing.assert_allclose(np.linalg.norm(hf.normal_at(xy), axis=-1), 1.0, atol=1e-12)


def test_height_at_vertices_shapes_and_clamping() -> None:
    heights = np.array([[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]])
    hf = HeightField.from_resolution(heights, 0.5, center_xy=(10.0, 20.0))
    assert hf.half_extent_xy == (0.5, 0.25)
    assert (hf.resolution, hf.z_min, hf.z_max) == (0.5, 0.0, 5.0)
    # Vertex (i, j) sits at (9.5 + 0.5 j, 19.75 + 0.5 i).
    jj, ii = np.meshgrid(np.arange(3), np.arange(2))
    vertices = np.stack([9.5 + 0.5 * jj, 19.75 + 0.5 * ii], axis=-1)  # (2, 3, 2)
    np.testing.assert_allclose(hf.height_at(vertices), heights, atol=1e-12)
    assert hf.height_at(np.zeros((4, 5, 2))).shape == (4, 5)
    assert hf.normal_at(np.zeros((4, 5, 2))).shape == (4, 5, 3)
    # Outside: clamped to the border, and the normal has no slope along a clamped axis.
    outside = np.array([[0.0, 0.0], [100.0, 19.75], [9.75, -50.0], [9.75, 50.0]])
    np.testing.assert_allclose(hf.height_at(outside), [0.0, 2.0, 0.5, 3.5], atol=1e-12)
    n = hf.normal_at(outside)
    np.testing.assert_allclose(n[0], [0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(n[2, 1], 0.0, atol=1e-12)
    assert n[2, 0] < 0.0  # still slopes up along +x (dz/dx = 2 m/m)
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 2\)"):
        hf.height_at(np.zeros((5, 3)))


def test_heightfield_validation() -> None:
    with pytest.raises(ValueError, match="nrow >= 2 and ncol >= 2"):
        HeightField(np.zeros((1, 5)))
    with pytest.raises(ValueError, match="cells must be square"):
        HeightField(np.zeros((3, 5)), half_extent_xy=(1.0, 1.0))
    with pytest.raises(ValueError, match="finite"):
        HeightField(np.array([[0.0, np.nan], [0.0, 0.0]]))
    with pytest.raises(ValueError, match="half_extent_xy must be 2 finite numbers > 0"):
        HeightField(np.zeros((2, 2)), half_extent_xy=(-1.0, -1.0))
    source = np.zeros((2, 2))
    hf = HeightField(source)
    source[0, 0] = 5.0  # the field keeps its own read-only copy
    assert hf.heights[0, 0] == 0.0
    assert not hf.heights.flags.writeable


# ---------------------------------------------------------------------- generators
def test_tile_shape_and_validation() -> None:
    assert tile_shape((8.0, 8.0), 0.05) == (161, 161)
    assert tile_shape((6.0, 4.0), 0.1) == (41, 61)
    with pytest.raises(ValueError, match="whole multiple of resolution"):
        tile_shape((8.03, 8.0), 0.05)
    with pytest.raises(ValueError, match="resolution must be a finite number > 0"):
        tile_shape((8.0, 8.0), 0.0)


@pytest.mark.parametrize("kind", ["rough", "steps"])
def test_random_kinds_are_deterministic_by_seed(kind: str) -> None:
    a = make_tile(kind, seed=11, difficulty=0.6)
    b = make_tile(kind, seed=11, difficulty=0.6)
    c = make_tile(kind, seed=12, difficulty=0.6)
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a - c)) > 0.01


@pytest.mark.parametrize("kind", ["flat", "stairs"])
def test_deterministic_kinds_ignore_seed(kind: str) -> None:
    np.testing.assert_array_equal(
        make_tile(kind, seed=1, difficulty=0.3), make_tile(kind, seed=2, difficulty=0.3)
    )


def test_flat_is_zero() -> None:
    assert np.all(make_tile("flat", 0, 1.0) == 0.0)


def test_rough_amplitude_grows_with_difficulty() -> None:
    p2p = [np.ptp(make_tile("rough", 5, d)) for d in (0.0, 0.25, 0.5, 0.75, 1.0)]
    assert np.all(np.diff(p2p) > 0)
    # Noise of peak-to-peak 0.02 + 0.10 d; the lattice extremes come close to it.
    assert 0.018 < p2p[0] <= 0.02
    assert 0.11 < p2p[-1] <= 0.12


def test_steps_height_grows_with_difficulty() -> None:
    tops = [make_tile("steps", 5, d).max() for d in (0.0, 0.5, 1.0)]
    assert np.all(np.diff(tops) > 0)
    assert 0.04 < tops[0] <= 0.05
    assert 0.18 < tops[-1] <= 0.20
    tile = make_tile("steps", 5, 1.0)
    assert 0.3 < np.mean(tile > 0) < 0.7  # bricks cover a good part of the tile


@pytest.mark.parametrize(("difficulty", "riser"), [(0.0, 0.05), (0.5, 0.125), (1.0, 0.20)])
def test_stairs_step_height(difficulty: float, riser: float) -> None:
    tile = make_tile("stairs", 0, difficulty)  # 8 m tile, 0.05 m resolution
    centre_row = tile[80]
    rises = np.diff(centre_row[:81])  # tile edge -> centre along +x
    np.testing.assert_allclose(rises[rises != 0], riser, atol=1e-12)
    # 12 risers on the way up, 0.3 m (6 cells) apart, the top one at the pad edge.
    assert np.count_nonzero(rises) == 12
    assert np.all(np.diff(np.flatnonzero(rises)) == 6)
    assert tile[0, 0] == 0.0
    np.testing.assert_allclose(tile[80, 80], 12 * riser, atol=1e-12)


@pytest.mark.parametrize("kind", sorted(TERRAIN_KINDS))
@pytest.mark.parametrize("difficulty", [0.0, 1.0])
def test_spawn_pad_is_flat(kind: str, difficulty: float) -> None:
    resolution = 0.05
    tile = make_tile(kind, 9, difficulty, resolution=resolution)
    half = round(0.5 * SPAWN_PAD_SIZE / resolution)  # 10 cells
    c = tile.shape[0] // 2
    pad = tile[c - half : c + half + 1, c - half : c + half + 1]
    assert pad.shape == (21, 21)
    assert np.all(pad == tile[c, c])


def test_generator_input_validation() -> None:
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match=r"difficulty must be in \[0, 1\]"):
            make_tile("rough", 0, bad)
    with pytest.raises(ValueError, match="difficulty must be a number"):
        make_tile("rough", 0, "hard")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"valid kinds: \['flat', 'rough', 'stairs', 'steps'\]"):
        make_tile("lava", 0, 0.5)
    with pytest.raises(ValueError, match="seed must be an int >= 0"):
        make_tile("rough", -1, 0.5)
    with pytest.raises(ValueError, match="whole multiple of resolution"):
        make_tile("steps", 0, 0.5, size_xy=(8.0, 8.01))


# ---------------------------------------------------------------------- grid
def small_grid(num_rows: int = 3, seed: int = 4) -> TerrainGrid:
    return TerrainGrid(
        kinds=("rough", "steps", "stairs", "flat"),
        num_rows=num_rows,
        seed=seed,
        tile_size_xy=(4.0, 3.0),
        resolution=0.1,
        border=1.0,
    )


def test_grid_layout_and_difficulty() -> None:
    grid = small_grid()
    assert (grid.num_rows, grid.num_cols) == (3, 4)
    hf = grid.heightfield
    # x: 4 tiles of 4 m + 2 x 1 m border; y: 3 tiles of 3 m + 2 x 1 m border.
    assert hf.heights.shape == (111, 181)
    assert hf.half_extent_xy == pytest.approx((9.0, 5.5))
    assert [grid.difficulty(r) for r in range(3)] == [0.0, 0.5, 1.0]
    assert grid.tile_center_xy(0, 0) == pytest.approx((-9.0 + 1.0 + 2.0, -5.5 + 1.0 + 1.5))
    # Border is flat ground.
    border = round(1.0 / 0.1)
    assert np.all(hf.heights[:border] == 0.0) and np.all(hf.heights[:, -border:] == 0.0)
    with pytest.raises(ValueError, match=r"rows 0\.\.2, cols 0\.\.3"):
        grid.tile_origin(3, 0)
    with pytest.raises(ValueError, match=r"unknown terrain kinds \['ice'\]"):
        TerrainGrid(kinds=("flat", "ice"))
    with pytest.raises(ValueError, match="num_rows must be an int >= 1"):
        TerrainGrid(num_rows=0)


def test_grid_tiles_are_seeded_by_seed_row_col() -> None:
    grid = small_grid()
    np.testing.assert_array_equal(small_grid().heightfield.heights, grid.heightfield.heights)
    assert np.max(np.abs(small_grid(seed=5).heightfield.heights - grid.heightfield.heights)) > 0.01
    # A tile does not depend on the rest of the grid (here: an extra column).
    wider = TerrainGrid(
        kinds=(*grid.kinds, "rough"), num_rows=3, seed=4, tile_size_xy=(4.0, 3.0), resolution=0.1
    )
    np.testing.assert_array_equal(wider.make_tile(1, 1), grid.make_tile(1, 1))
    # Rows of one kind differ in difficulty, so in magnitude.
    assert np.ptp(grid.make_tile(2, 0)) > np.ptp(grid.make_tile(0, 0))


def test_grid_tile_origins_lie_on_flat_pads() -> None:
    grid = small_grid()
    hf = grid.heightfield
    model = hf.to_mujoco()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    origins = grid.tile_origins()
    assert origins.shape == (3, 4, 3)
    z_ray, normals = cast_down(model, data, origins.reshape(-1, 3)[:, :2])
    np.testing.assert_allclose(origins.reshape(-1, 3)[:, 2], z_ray, atol=1e-6)
    np.testing.assert_allclose(normals[:, 2], 1.0, atol=1e-12)
    offsets = np.linspace(-0.5, 0.5, 11) * SPAWN_PAD_SIZE
    pad_xy = np.stack(np.meshgrid(offsets, offsets), axis=-1).reshape(-1, 2)
    for row in range(grid.num_rows):
        for col in range(grid.num_cols):
            x, y, z = grid.tile_origin(row, col)
            np.testing.assert_allclose(hf.height_at(pad_xy + np.array([x, y])), z, atol=1e-12)
            assert z == grid.make_tile(row, col)[15, 20]  # the tile's centre vertex
    # Stairs origins climb with difficulty: 0.05 + 0.15 d risers, 4 steps on a 3 m tile.
    np.testing.assert_allclose(origins[:, 2, 2], 4 * np.array([0.05, 0.125, 0.20]), atol=1e-12)


# ---------------------------------------------------------------------- scenes
def test_bundled_scenes_load_and_build() -> None:
    assert SCENES_DIR.is_dir()
    assert available_scenes() == ["curriculum", "flat", "rough", "stairs", "steps"]
    assert load_scene("flat").build() is None
    rough = load_scene("rough")
    assert (rough.kind, rough.seed, rough.difficulty, rough.size) == ("rough", 0, 0.5, (8.0, 8.0))
    hf = rough.build()
    # built at the training terrains' resolution, so the policy meets the contacts it knows
    from lab.envs.locomotion.config import TerrainConfig

    assert rough.resolution == TerrainConfig().resolution == 0.1
    assert hf is not None and hf.heights.shape == (81, 81)
    np.testing.assert_array_equal(hf.heights, make_tile("rough", 0, 0.5, resolution=0.1))
    for name in ("steps", "stairs"):
        built = load_scene(name).build()
        assert built is not None and built.z_max > 0.1
    curriculum = load_scene("curriculum")
    grid = curriculum.build_grid()
    assert (grid.num_rows, grid.kinds) == (10, ("flat", "rough", "steps", "stairs"))


def test_load_scene_errors_and_explicit_paths(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"available scenes: \['curriculum', 'flat'"):
        load_scene("moon")
    good = tmp_path / "bumpy.toml"
    good.write_text('kind = "rough"\nseed = 3\ndifficulty = 1.0\nsize = [2.0, 2.0]\n')
    scene = load_scene(good)
    assert scene == Scene(kind="rough", seed=3, difficulty=1.0, size=(2.0, 2.0), name="bumpy")
    assert load_scene(str(good)).seed == 3
    bad_key = tmp_path / "typo.toml"
    bad_key.write_text('kind = "rough"\ndifficuly = 0.5\n')
    with pytest.raises(ValueError, match=r"typo\.toml.*unknown scene keys \['difficuly'\]"):
        load_scene(bad_key)
    bad_value = tmp_path / "hard.toml"
    bad_value.write_text('kind = "steps"\ndifficulty = 2.0\n')
    with pytest.raises(ValueError, match=r"hard\.toml.*difficulty must be in \[0, 1\]"):
        load_scene(bad_value)
    bad_toml = tmp_path / "broken.toml"
    bad_toml.write_text("kind = \n")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_scene(bad_toml)
    with pytest.raises(ValueError, match="does not exist"):
        load_scene(tmp_path / "missing.toml")
    with pytest.raises(ValueError, match=r"unknown scene 'x': no scenes folder"):
        load_scene("x", scenes_dir=tmp_path / "nowhere")
    with pytest.raises(ValueError, match=r"scene kind must be one of"):
        Scene(kind="lava")


def test_the_drawn_terrain_is_capped_and_exact_at_its_samples():
    """The browser's terrain mesh: a grid over the cap is drawn from every k-th sample
    (the curriculum's 1681 x 721 from 421 x 181), whose heights are the heightfield's
    own; a small grid (rough, 81 x 81) is drawn whole."""
    from lab.app.drawing import TERRAIN_MAX_VERTICES, terrain_mesh
    from lab.terrain import load_scene

    cur = load_scene("curriculum").build_grid().heightfield
    m = terrain_mesh(cur)
    assert len(m.vertices) == 421 * 181 <= TERRAIN_MAX_VERTICES
    np.testing.assert_allclose(m.vertices[:, 2], cur.heights[::4, ::4].ravel())
    assert m.bounds.tolist()[0][:2] == [-18.0, -42.0] and m.bounds.tolist()[1][:2] == [18.0, 42.0]
    rough = load_scene("rough").build()
    assert rough is not None
    r = terrain_mesh(rough)
    assert len(r.vertices) == rough.heights.size == 81 * 81
    np.testing.assert_allclose(r.vertices[:, 2], rough.heights.ravel())
