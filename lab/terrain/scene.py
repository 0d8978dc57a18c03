"""`Scene`: a terrain described by a TOML file in the repository's ``scenes/`` folder.

A scene file holds flat top-level keys (see ``scenes/README.md``)::

    kind = "rough"          # a TERRAIN_KINDS name, or "curriculum" for a TerrainGrid
    seed = 0                # int >= 0
    difficulty = 0.5        # [0, 1]; single tiles only
    size = [8.0, 8.0]       # tile (x, y) in m
    resolution = 0.05       # vertex spacing in m
    # curriculum only:
    kinds = ["flat", "rough", "steps", "stairs"]
    rows = 10
    border = 2.0

`load_scene` takes a scene name (``"rough"`` -> ``scenes/rough.toml``) or a path to any TOML
file, so an installed package without the repository can still load scenes. Bad files raise
`ValueError` naming the file, the key and what is allowed; nothing is half-loaded.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from lab.paths import SCENES_DIR
from lab.terrain.generators import (
    DEFAULT_RESOLUTION,
    DEFAULT_TILE_SIZE,
    TERRAIN_KINDS,
    make_tile,
    tile_shape,
)
from lab.terrain.grid import DEFAULT_BORDER, TerrainGrid
from lab.terrain.heightfield import HeightField

__all__ = ["CURRICULUM", "SCENES_DIR", "Scene", "available_scenes", "load_scene"]

"""The repository's ``scenes/`` folder (two levels above ``lab/terrain``)."""

CURRICULUM = "curriculum"
"""`Scene.kind` of a scene that describes a `TerrainGrid` rather than one tile."""


@dataclass(frozen=True)
class Scene:
    """One terrain scene: a single tile (``kind`` in `TERRAIN_KINDS`) or a curriculum grid.

    Attributes:
        kind: a `TERRAIN_KINDS` name, or ``"curriculum"``.
        seed: seed (int >= 0) of the tile, or base seed of the grid.
        difficulty: [0, 1]; used by single tiles only.
        size: (x, y) edge lengths of a tile in m, whole multiples of ``resolution``.
        resolution: vertex spacing in m.
        kinds: curriculum only: kind of each grid column.
        rows: curriculum only: number of difficulty levels.
        border: curriculum only: width of the flat margin in m.
        name: the scene's name (file stem); informational.
        description: free text; informational.
    """

    kind: str
    seed: int = 0
    difficulty: float = 0.0
    size: tuple[float, float] = DEFAULT_TILE_SIZE
    resolution: float = DEFAULT_RESOLUTION
    kinds: tuple[str, ...] = field(default_factory=lambda: tuple(TERRAIN_KINDS))
    rows: int = 10
    border: float = DEFAULT_BORDER
    name: str = ""
    description: str = ""

    def __post_init__(self) -> None:
        valid = [*sorted(TERRAIN_KINDS), CURRICULUM]
        if self.kind not in valid:
            raise ValueError(f"scene kind must be one of {valid}; got {self.kind!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"scene seed must be an int >= 0; got {self.seed!r}")
        if isinstance(self.difficulty, bool) or not isinstance(self.difficulty, (int, float)):
            raise ValueError(
                f"scene difficulty must be a number in [0, 1]; got {self.difficulty!r}"
            )
        if not 0.0 <= self.difficulty <= 1.0:
            raise ValueError(f"scene difficulty must be in [0, 1]; got {self.difficulty!r}")
        size = self.size
        if (
            not isinstance(size, (tuple, list))
            or len(size) != 2
            or not all(isinstance(s, (int, float)) and not isinstance(s, bool) for s in size)
        ):
            raise ValueError(f"scene size must be two numbers [x, y] in m; got {size!r}")
        object.__setattr__(self, "size", (float(size[0]), float(size[1])))
        if isinstance(self.resolution, bool) or not isinstance(self.resolution, (int, float)):
            raise ValueError(f"scene resolution must be a number > 0 (m); got {self.resolution!r}")
        tile_shape(self.size, self.resolution)  # raises on a bad size / resolution pair
        if isinstance(self.kinds, str) or not isinstance(self.kinds, (tuple, list)):
            raise ValueError(f"scene kinds must be a list of {sorted(TERRAIN_KINDS)}")
        object.__setattr__(self, "kinds", tuple(self.kinds))
        if self.kind == CURRICULUM:
            unknown = [k for k in self.kinds if k not in TERRAIN_KINDS]
            if not self.kinds or unknown:
                raise ValueError(
                    f"scene kinds must be a non-empty list of {sorted(TERRAIN_KINDS)}; "
                    f"got {list(self.kinds)!r}"
                )
            if isinstance(self.rows, bool) or not isinstance(self.rows, int) or self.rows < 1:
                raise ValueError(f"scene rows must be an int >= 1; got {self.rows!r}")
            if isinstance(self.border, bool) or not isinstance(self.border, (int, float)):
                raise ValueError(f"scene border must be a number >= 0 (m); got {self.border!r}")
            if not (math.isfinite(self.border) and self.border >= 0):
                raise ValueError(f"scene border must be a number >= 0 (m); got {self.border!r}")

    @classmethod
    def from_dict(cls, data: dict[str, object], name: str = "") -> Scene:
        """Builds a scene from parsed TOML; unknown keys raise, listing the allowed ones."""
        allowed = [f.name for f in fields(cls) if f.name != "name"]
        unknown = sorted(set(data) - set(allowed))
        if unknown:
            raise ValueError(f"unknown scene keys {unknown}; allowed keys: {allowed}")
        if "kind" not in data:
            raise ValueError(f"a scene needs a 'kind' key; allowed keys: {allowed}")
        kwargs: dict[str, Any] = dict(data)
        for key in ("size", "kinds"):
            if isinstance(kwargs.get(key), list):
                kwargs[key] = tuple(kwargs[key])
        return cls(name=name, **kwargs)

    @property
    def is_flat(self) -> bool:
        """True when the scene is flat ground, best simulated as a plane."""
        return self.kind == "flat"

    def build_grid(self) -> TerrainGrid:
        """The `TerrainGrid` of a curriculum scene (centred at the world origin)."""
        if self.kind != CURRICULUM:
            raise ValueError(
                f"build_grid needs a scene of kind {CURRICULUM!r}; this one is {self.kind!r}"
            )
        return TerrainGrid(
            kinds=self.kinds,
            num_rows=self.rows,
            seed=self.seed,
            tile_size_xy=self.size,
            resolution=self.resolution,
            border=self.border,
        )

    def build(self) -> HeightField | None:
        """The scene's terrain centred at the world origin, or None for flat ground.

        None means: use a ``<geom type="plane">`` at z = 0 (cheaper than a flat hfield).
        A curriculum scene returns its grid's heightfield (use `build_grid` for the tile
        origins).
        """
        if self.is_flat:
            return None
        if self.kind == CURRICULUM:
            return self.build_grid().heightfield
        heights = make_tile(
            self.kind, self.seed, self.difficulty, size_xy=self.size, resolution=self.resolution
        )
        return HeightField.from_resolution(heights, self.resolution, center_xy=(0.0, 0.0))


def available_scenes(scenes_dir: Path = SCENES_DIR) -> list[str]:
    """Sorted names of the ``*.toml`` scene files in ``scenes_dir`` (empty if it is missing)."""
    if not scenes_dir.is_dir():
        return []
    return sorted(p.stem for p in scenes_dir.glob("*.toml"))


def _looks_like_path(name_or_path: str | os.PathLike[str]) -> bool:
    if isinstance(name_or_path, os.PathLike):
        return True
    return name_or_path.endswith(".toml") or "/" in name_or_path or os.sep in name_or_path


def load_scene(name_or_path: str | os.PathLike[str], scenes_dir: Path = SCENES_DIR) -> Scene:
    """Loads a scene by name (``scenes/<name>.toml``) or from an explicit TOML path.

    Raises:
        ValueError: unknown scene name (lists the available ones), missing file, invalid
            TOML, or invalid contents; the message names the file.
    """
    if _looks_like_path(name_or_path):
        path = Path(name_or_path)
        if not path.is_file():
            raise ValueError(f"scene file {str(path)!r} does not exist")
    else:
        name = str(name_or_path)
        path = scenes_dir / f"{name}.toml"
        if not path.is_file():
            available = available_scenes(scenes_dir)
            if not available:
                raise ValueError(
                    f"unknown scene {name!r}: no scenes folder at {str(scenes_dir)!r}; "
                    f"pass an explicit path to a .toml file"
                )
            raise ValueError(f"unknown scene {name!r}; available scenes: {available}")
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"scene file {str(path)!r} is not valid TOML: {e}") from None
    try:
        return Scene.from_dict(data, name=path.stem)
    except (ValueError, TypeError) as e:
        raise ValueError(f"scene file {str(path)!r}: {e}") from None
