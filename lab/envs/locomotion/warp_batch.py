"""The training env's simulations on MuJoCo Warp, behind the part of ``mujoco.batch.Batch``
that ``LocomotionEnv`` uses: ``bind`` (per-simulation state arrays), ``expand``
(per-simulation model fields), ``reset``, ``forward`` and ``step``.

The model is the env's own ``mujoco.MjModel`` (one MJCF from the robot description and the
terrain), placed on the Warp device by ``mujoco_warp.put_model``; ``nworld`` worlds share
it. MuJoCo Warp computes in float32 (MuJoCo C in float64), so the two backends agree to
float32 rounding, which grows along a trajectory as contacts amplify it.

On the CPU device a Warp array's ``numpy()`` is a view of its memory, so the arrays that
``bind`` and ``expand`` return are the simulation's own: the env writes controls and reads
state through them without copies, exactly as with ``mujoco.batch``. On CUDA that view
does not exist; the env's terms would have to run on device tensors, which they do not
yet, so a CUDA device is refused with that reason.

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
    ``"cpu"`` (``"cuda"`` is refused: see the module docstring)."""

    def __init__(self, model: mujoco.MjModel, n: int, device: str = "cpu") -> None:
        if not device.startswith("cpu"):
            raise ValueError(
                f"the warp backend runs the env on device 'cpu' only, got {device!r}: on "
                "CUDA the env's observation and reward terms would have to run on device "
                "tensors, and they run on numpy"
            )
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
    def bind(self, name: str) -> np.ndarray:
        """The (n, ...) state array ``name`` of every simulation (an ``MjData`` field),
        a view that reads and writes the simulation's own memory."""
        arr = getattr(self.d, name, None)
        if arr is None:
            raise AttributeError(f"MuJoCo Warp's Data has no field {name!r}")
        view = arr.numpy()
        if view.shape[0] != self.nsim:
            raise ValueError(f"Data.{name} has shape {view.shape}, not one row per world")
        return view

    def expand(self, name: str) -> np.ndarray:
        """The model field ``name`` made per-simulation ((n, ...), each row a copy of the
        shared value), as a view that the next steps read."""
        wp = self._wp
        arr = getattr(self.m, name, None)
        if arr is None:
            raise AttributeError(f"MuJoCo Warp's Model has no field {name!r}")
        shared = arr.numpy()
        base = getattr(self.mjmodel, name)
        if shared.shape[1:] != base.shape and shared.shape != base.shape:
            raise ValueError(f"Model.{name} has shape {shared.shape}; expected a world axis")
        rows = shared.reshape((-1, *base.shape))[:1]
        tiled = np.repeat(rows, self.nsim, axis=0)
        new = wp.array(tiled, dtype=arr.dtype, device=self.device)
        setattr(self.m, name, new)
        return new.numpy()

    # -- stepping ----------------------------------------------------------------------
    def _mask(self, ids: Any) -> Any:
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
