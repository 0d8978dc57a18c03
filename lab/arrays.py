"""One term code for numpy arrays and torch tensors: the array namespace of an input.

The locomotion terms (observations, rewards, terminations, the robot state, leg
kinematics, terrain lookups, wrench frames) are written once against ``xp``, the module of
their input arrays: ``numpy`` for the CPU env (``mujoco.batch``) and the app's single
robot, ``torch`` for tensors on any device (the MuJoCo Warp backend). They call only
functions that both modules provide with numpy's signature (``xp.sum(x, axis=-1)``,
``xp.where``, ``xp.clip``, ``xp.einsum``, ``xp.stack(..., axis=...)``, ...), and, for the
few calls that differ, the helpers below.

On the CPU the two namespaces agree to float64 rounding: the elementwise maths of numpy
and torch may differ in the last bit of a transcendental (``sin``, ``exp``, ``arctan2``).
"""

from __future__ import annotations

import sys
from types import ModuleType
from typing import Any

import numpy as np

Array = Any  # a numpy array or a torch tensor


def _torch() -> ModuleType | None:
    return sys.modules.get("torch")  # a tensor exists only once torch is imported


def is_tensor(x: Any) -> bool:
    if type(x) is np.ndarray:  # the numpy path's common case, without the module lookup
        return False
    torch = _torch()
    return torch is not None and isinstance(x, torch.Tensor)


def namespace(*xs: Any) -> ModuleType:
    """``torch`` when any of ``xs`` is a tensor, else ``numpy``."""
    for x in xs:
        if is_tensor(x):
            torch = _torch()
            assert torch is not None
            return torch
    return np


_CONSTANTS: dict[tuple, Any] = {}  # small constants already on a device
_CACHED_MAX = 256  # elements: constants up to this size are kept per device and dtype
_CACHE_ENTRIES = 4096  # beyond this many the cache starts over (it holds constants)


def _np_dtype(ref: Any) -> Any:
    """The numpy dtype of arrays made like ``ref``: float64 for any floating ``ref`` (the
    numpy path computes in float64, as MuJoCo C does, also over float32 Warp arrays),
    else ``ref``'s own."""
    dt = np.asarray(ref).dtype
    return np.float64 if np.issubdtype(dt, np.floating) else dt


def like(ref: Array, values: Any) -> Array:
    """``values`` (a constant array, scalar or tensor) as an array of ``ref``'s kind and
    device: a float64 numpy array for a floating numpy ``ref``, a tensor of ``ref``'s dtype
    for a tensor. For a tensor ``ref`` a small constant is copied to the device once and
    reused (the caller must not write into the result)."""
    if not is_tensor(ref):
        return np.asarray(values, dtype=_np_dtype(ref))
    torch = _torch()
    assert torch is not None
    if isinstance(values, torch.Tensor):
        return values.to(device=ref.device, dtype=ref.dtype)
    a = np.asarray(values)
    if a.size > _CACHED_MAX:
        return torch.tensor(a, dtype=ref.dtype, device=ref.device)
    key = (a.tobytes(), a.shape, a.dtype.str, ref.device, ref.dtype)
    out = _CONSTANTS.get(key)
    if out is None:
        if len(_CONSTANTS) >= _CACHE_ENTRIES:
            _CONSTANTS.clear()
        out = _CONSTANTS[key] = torch.tensor(a, dtype=ref.dtype, device=ref.device)
    return out


def copy(x: Array) -> Array:
    """A copy that owns its memory (``ndarray.copy`` / ``Tensor.clone``)."""
    return x.clone() if is_tensor(x) else x.copy()


def as_float(x: Array, ref: Array) -> Array:
    """``x`` (e.g. boolean) as floats: ``ref``'s dtype for tensors, float64 for numpy."""
    return x.to(ref.dtype) if is_tensor(x) else x.astype(_np_dtype(ref))


def empty(ref: Array, shape: tuple[int, ...]) -> Array:
    """An uninitialised array of ``shape`` with ``ref``'s kind, dtype and device (numpy:
    float64 for a floating ``ref``)."""
    if is_tensor(ref):
        torch = _torch()
        assert torch is not None
        return torch.empty(shape, dtype=ref.dtype, device=ref.device)
    return np.empty(shape, dtype=_np_dtype(ref))


def uniform(rng: Any, low: float, high: float, ref: Array) -> Array:
    """U(low, high) samples shaped like ``ref`` (``draw_uniform``)."""
    return draw_uniform(rng, low, high, tuple(ref.shape), ref)


def as_float32(x: Array) -> Array:
    """``x`` as float32 (the observations' dtype)."""
    if is_tensor(x):
        torch = _torch()
        assert torch is not None
        return x.to(torch.float32)
    return x.astype(np.float32)


def as_index(x: Array) -> Array:
    """``x`` (whole-valued floats) as integer indices (``intp`` / ``int64``)."""
    return x.long() if is_tensor(x) else x.astype(np.intp)


def take(flat: Array, index: Array) -> Array:
    """``flat[index]`` for a 1-D ``flat`` and an integer ``index`` of any shape."""
    if is_tensor(flat):
        torch = _torch()
        assert torch is not None
        return torch.take(flat, index)
    return flat.take(index)


def zeros(ref: Array, shape: tuple[int, ...]) -> Array:
    """Zeros of ``shape`` with ``ref``'s kind, dtype and device."""
    out = empty(ref, shape)
    out[...] = 0
    return out


def contiguous(x: Array) -> Array:
    """``x`` laid out contiguously (a copy when it is a strided view)."""
    return x.contiguous() if is_tensor(x) else np.ascontiguousarray(x)


def to_numpy(x: Array) -> np.ndarray:
    """A numpy copy of ``x`` (from any device)."""
    return x.detach().cpu().numpy().copy() if is_tensor(x) else np.array(x)


def torch_generator(rng: np.random.Generator, ref: Array) -> Any:
    """A ``torch.Generator`` on ``ref``'s device seeded from ``rng`` (one draw from it)."""
    torch = _torch()
    assert torch is not None
    g = torch.Generator(device=ref.device)
    g.manual_seed(int(rng.integers(2**63)))
    return g


def draw_uniform(rng: Any, low: Any, high: Any, shape: tuple[int, ...], ref: Array) -> Array:
    """U(low, high) of ``shape`` (``low``, ``high``: scalars or arrays broadcasting to it):
    ``rng.uniform`` for numpy, ``low + (high - low) U(0, 1)`` from a ``torch.Generator``
    for a tensor ``ref``."""
    if not is_tensor(ref):
        return rng.uniform(low, high, shape)
    torch = _torch()
    assert torch is not None
    u = torch.rand(shape, generator=rng, dtype=ref.dtype, device=ref.device)
    return low + (high - low) * u


def draw_normal(rng: Any, shape: tuple[int, ...], ref: Array) -> Array:
    """Standard normal samples of ``shape`` (numpy ``Generator`` or ``torch.Generator``)."""
    return _draw(rng, shape, ref, "standard_normal", "randn")


def draw_random(rng: Any, shape: tuple[int, ...], ref: Array) -> Array:
    """U(0, 1) samples of ``shape`` (numpy ``Generator`` or ``torch.Generator``)."""
    return _draw(rng, shape, ref, "random", "rand")


def _draw(rng: Any, shape: tuple[int, ...], ref: Array, numpy_fn: str, torch_fn: str) -> Array:
    """``rng.<numpy_fn>(shape)`` for a numpy ``ref``, else ``torch.<torch_fn>`` on ``rng``
    with ``ref``'s dtype and device."""
    if not is_tensor(ref):
        return getattr(rng, numpy_fn)(shape)
    torch = _torch()
    assert torch is not None
    return getattr(torch, torch_fn)(shape, generator=rng, dtype=ref.dtype, device=ref.device)


def flatnonzero(mask: Array) -> Array:
    """Indices of the set entries of a 1-D boolean ``mask``."""
    if is_tensor(mask):
        return mask.nonzero().reshape(-1)
    return np.flatnonzero(mask)


def draw_integers(rng: Any, low: int, high: int, shape: tuple[int, ...], ref: Array) -> Array:
    """Integers uniform in [low, high) of ``shape`` (numpy ``Generator`` or
    ``torch.Generator`` on ``ref``'s device)."""
    if not is_tensor(ref):
        return rng.integers(low, high, size=shape)
    torch = _torch()
    assert torch is not None
    return torch.randint(low, high, shape, generator=rng, device=ref.device)
