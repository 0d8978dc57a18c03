"""Seeded curriculum terrains as MuJoCo heightfields, plus a vectorised height lookup.

Modules:
    heightfield  `HeightField`: heights on MuJoCo's hfield grid, `height_at` / `normal_at`
                 on MuJoCo's exact triangulation, MJCF snippets and `write_to_model`
    generators   tile generators ``f(rng, difficulty, size_xy, resolution)`` and
                 `TERRAIN_KINDS` / `make_tile`
    grid         `TerrainGrid`: rows = difficulty levels, columns = kinds, one heightfield
    scene        `Scene` / `load_scene`: terrains described by ``scenes/*.toml``

Only numpy and MuJoCo are imported.
"""

from lab.terrain.generators import (
    DEFAULT_RESOLUTION,
    DEFAULT_TILE_SIZE,
    SPAWN_PAD_SIZE,
    TERRAIN_KINDS,
    TerrainGenerator,
    flat,
    make_tile,
    rough,
    stairs,
    steps,
    tile_shape,
)
from lab.terrain.grid import DEFAULT_BORDER, TerrainGrid
from lab.terrain.heightfield import HeightField
from lab.terrain.scene import CURRICULUM, SCENES_DIR, Scene, available_scenes, load_scene

__all__ = [
    "CURRICULUM",
    "DEFAULT_BORDER",
    "DEFAULT_RESOLUTION",
    "DEFAULT_TILE_SIZE",
    "SCENES_DIR",
    "SPAWN_PAD_SIZE",
    "TERRAIN_KINDS",
    "HeightField",
    "Scene",
    "TerrainGenerator",
    "TerrainGrid",
    "available_scenes",
    "flat",
    "load_scene",
    "make_tile",
    "rough",
    "stairs",
    "steps",
    "tile_shape",
]
