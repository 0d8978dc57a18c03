"""The training env's simulations on MuJoCo Warp, behind the part of ``mujoco.batch.Batch``
that ``LocomotionEnv`` uses: ``bind`` (per-simulation state arrays), ``expand``
(per-simulation model fields), ``reset``, ``forward`` and ``step``.

The model is the env's own ``mujoco.MjModel`` (one MJCF from the robot description and the
terrain), placed on the Warp device by ``mujoco_warp.put_model``; ``nworld`` worlds share
it. MuJoCo Warp computes in float32 (MuJoCo C in float64), so the two backends agree to
float32 rounding, which grows along a trajectory as contacts amplify it.

On the CPU device a Warp array's ``numpy()`` is a view of its memory, so the arrays that
``bind`` and ``expand`` return are the simulation's own: the env writes controls and reads
state through them without copies, exactly as with ``mujoco.batch``. ``bind_tensor`` and
``expand_tensor`` return torch tensors over the same memory (``warp.to_torch``) on any
device, CUDA included: an env with ``arrays="torch"`` computes on them in place.

``step`` follows ``mj_step``: derived quantities describe the state before the last
substep. ``cfrc_ext`` (contact plus applied forces per body, which the env reads) is
computed after the steps by ``rne_postconstraint``, as MuJoCo C computes it inside its
step.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

# per-world contact and constraint capacity (MuJoCo Warp preallocates them): four feet and
# the knees and shanks touching the ground or a step, with room to spare
CONTACTS_PER_WORLD = 64
CONSTRAINTS_PER_WORLD = 512


def warp_available() -> bool:
    """Whether ``mujoco_warp`` (and Warp) import."""
    try:
        import mujoco_warp  # noqa: F401
        import warp  # noqa: F401
    except ImportError:
        return False
    return True


class WarpBatch:
    """``n`` simulations of ``model`` on MuJoCo Warp (module docstring). ``device``:
    ``"cpu"`` or ``"cuda[:k]"`` (then only the tensor views apply)."""

    def __init__(self, model: mujoco.MjModel, n: int, device: str = "cpu") -> None:
        if not (device == "cpu" or device.startswith("cuda")):
            raise ValueError(f"the warp backend's device is 'cpu' or 'cuda[:k]', got {device!r}")
        if not warp_available():
            raise ImportError("the warp backend needs mujoco-warp: pip install mujoco-warp")
        import mujoco_warp as mjw
        import warp as wp

        wp.config.quiet = True  # type: ignore[attr-defined]  # no per-module compile lines
        wp.init()
        self._mjw, self._wp = mjw, wp
        self.device = device
        self.nsim = n
        self.mjmodel = model
        with wp.ScopedDevice(device):
            self.m = mjw.put_model(model)
            data = mujoco.MjData(model)
            self.d = mjw.put_data(
                model,
                data,
                nworld=n,
                nconmax=CONTACTS_PER_WORLD,
                njmax=CONSTRAINTS_PER_WORLD,
            )
        self._reset_mask = wp.zeros(n, dtype=bool, device=device)

    # -- arrays ------------------------------------------------------------------------
    def _data_array(self, name: str) -> Any:
        arr = getattr(self.d, name, None)
        if arr is None:
            raise AttributeError(f"MuJoCo Warp's Data has no field {name!r}")
        if arr.shape[0] != self.nsim:
            raise ValueError(f"Data.{name} has shape {arr.shape}, not one row per world")
        return arr

    def bind(self, name: str) -> np.ndarray:
        """The (n, ...) state array ``name`` of every simulation (an ``MjData`` field),
        a view that reads and writes the simulation's own memory (CPU device)."""
        return self._data_array(name).numpy()

    def bind_tensor(self, name: str) -> Any:
        """``bind`` as a torch tensor over the device array (no copy, any device)."""
        return self._wp.to_torch(self._data_array(name))

    def expand(self, name: str) -> np.ndarray:
        """The model field ``name`` made per-simulation ((n, ...), each row a copy of the
        shared value), as a view that the next steps read (CPU device)."""
        self._expand(name)
        return getattr(self.m, name).numpy()

    def expand_tensor(self, name: str) -> Any:
        """``expand`` as a torch tensor over the new per-simulation device array."""
        self._expand(name)
        return self._wp.to_torch(getattr(self.m, name))

    def _expand(self, name: str) -> None:
        arr = getattr(self.m, name, None)
        if arr is None:
            raise AttributeError(f"MuJoCo Warp's Model has no field {name!r}")
        base = np.asarray(getattr(self.mjmodel, name))
        shape = arr.numpy().shape  # with the vector dims (a host copy on CUDA, at build)
        if shape[1:] != base.shape and shape != base.shape:
            raise ValueError(f"Model.{name} has shape {shape}; expected a world axis")
        tiled = np.repeat(base[None], self.nsim, axis=0)  # once, at build
        setattr(self.m, name, self._wp.array(tiled, dtype=arr.dtype, device=self.device))

    # -- stepping ----------------------------------------------------------------------
    def _mask(self, ids: Any) -> Any:
        """The worlds ``ids`` (None: all; numpy or a tensor on the device) as a mask."""
        import sys

        torch = sys.modules.get("torch")
        if torch is not None and isinstance(ids, torch.Tensor):  # built on the device
            mask = torch.zeros(self.nsim, dtype=torch.bool, device=ids.device)
            mask[ids] = True
            return self._wp.from_torch(mask)
        mask = np.zeros(self.nsim, dtype=bool)
        mask[np.arange(self.nsim) if ids is None else np.asarray(ids, dtype=int)] = True
        self._reset_mask.assign(mask)
        return self._reset_mask

    def reset(self, ids: Any = None, stage: Any = None) -> None:
        """Reset the simulations ``ids`` (None: all) to the model's initial state
        (``qpos0``, zero velocity, controls and applied forces). ``stage`` is accepted
        for ``mujoco.batch`` compatibility; nothing is computed (``mjSTAGE_NONE``)."""
        with self._wp.ScopedDevice(self.device):
            self._mjw.reset_data(self.m, self.d, reset=self._mask(ids))

    def forward(self, ids: Any = None) -> None:
        """``mj_forward`` of every simulation (positions, velocities and accelerations of
        the current state; ``ids`` is accepted for compatibility: forward changes no
        state, so the others are unaffected), then the per-body contact forces."""
        with self._wp.ScopedDevice(self.device):
            self._mjw.forward(self.m, self.d)
            self._mjw.rne_postconstraint(self.m, self.d)

    def step(self, ids: Any = None, nstep: int = 1) -> None:
        """``nstep`` calls of ``mj_step`` in every simulation (``ids`` must be None: the
        env steps all of them), then the per-body contact forces."""
        if ids is not None:
            raise ValueError("the warp backend steps every simulation (ids=None)")
        with self._wp.ScopedDevice(self.device):
            for _ in range(nstep):
                self._mjw.step(self.m, self.d)
            self._mjw.rne_postconstraint(self.m, self.d)
