"""The training env's simulations and terrain: the physics backend (``mujoco.batch`` on
the CPU or MuJoCo Warp), its arrays as the env's kind (numpy or torch), and the ground the
robots walk on (a grid of terrain tiles, or a plane)."""

from __future__ import annotations

import warnings
from typing import Any

import mujoco
import mujoco.batch
import torch

from lab.envs.locomotion.config import LocomotionEnvConfig, TerrainConfig
from lab.envs.locomotion.observations import FlatGround, HeightLookup


def make_terrain(t: TerrainConfig) -> tuple[Any, HeightLookup, Any]:
    """(grid, height lookup, heightfield for the MJCF) of ``t``: a ``TerrainGrid`` of
    tiles (``mode`` "grid"), or none and a flat plane (``mode`` "plane")."""
    if t.mode == "plane":
        return None, FlatGround(), None
    if t.mode != "grid":
        raise ValueError(f"terrain.mode must be 'grid' or 'plane', got {t.mode!r}")
    from lab.terrain import TerrainGrid

    grid = TerrainGrid(
        kinds=t.kinds,
        num_rows=t.num_rows,
        seed=t.seed,
        tile_size_xy=(t.tile_size, t.tile_size),
        resolution=t.resolution,
        border=t.border,
        difficulty_range=t.difficulty_range,
    )
    return grid, grid.heightfield, grid.heightfield


def make_physics(cfg: LocomotionEnvConfig, model: mujoco.MjModel) -> Any:
    """The env's ``cfg.num_envs`` simulations of ``model`` on ``cfg.backend``."""
    if cfg.arrays not in ("numpy", "torch"):
        raise ValueError(f"arrays must be 'numpy' or 'torch', got {cfg.arrays!r}")
    if cfg.backend == "mujoco":
        if cfg.sim_device != "cpu":
            raise ValueError(
                f"the mujoco backend runs on the CPU; sim_device {cfg.sim_device!r} needs "
                "backend 'warp'"
            )
        return mujoco.batch.Batch(model, cfg.num_envs, nthread=cfg.num_threads)
    if cfg.backend == "warp":
        from lab.envs.locomotion.warp_batch import WarpBatch

        if cfg.arrays == "numpy" and cfg.sim_device != "cpu":
            raise ValueError(
                f"sim_device {cfg.sim_device!r} needs arrays 'torch': numpy arrays live on the host"
            )
        return WarpBatch(model, cfg.num_envs, device=cfg.sim_device)
    raise ValueError(f"backend must be 'mujoco' or 'warp', got {cfg.backend!r}")


def physics_array(batch: Any, name: str, kind: str, arrays: str) -> Any:
    """``batch.bind(name)`` (``kind`` "bind": per-simulation state) or
    ``batch.expand(name)`` ("expand": per-simulation model fields) as the env's kind of
    array (``arrays``): the numpy view itself, a tensor over the device array (MuJoCo
    Warp's ``bind_tensor`` / ``expand_tensor``), or a tensor over the numpy view's memory
    (``mujoco.batch``)."""
    view = getattr(batch, kind)
    if arrays == "numpy":
        return view(name)
    on_device = getattr(batch, f"{kind}_tensor", None)
    if on_device is not None:
        return on_device(name)
    with warnings.catch_warnings():  # outputs (forces) are read-only views; never written
        warnings.simplefilter("ignore", UserWarning)
        return torch.from_numpy(view(name))
