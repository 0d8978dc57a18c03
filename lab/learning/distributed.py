"""Data-parallel training over ``torch.distributed``, as started by ``torchrun``.

``torchrun --nproc-per-node N -m lab.train teacher ...`` starts N processes with
``WORLD_SIZE``, ``RANK`` and ``LOCAL_RANK`` in their environment. Each process steps its
own env batch (its own seed, ``seed_of``) and rsl-rl-lib synchronises the learning:

* at the start of ``learn``, rank 0's weights are broadcast (``broadcast_parameters``);
* every mini-batch's gradients of actor and critic are summed over the ranks and divided
  by the world size before the optimiser step (``reduce_parameters``), so every rank takes
  the same step;
* the observation normalisers' count, mean and variance are pooled over the ranks
  (``EmpiricalNormalization.update`` all-reduces once a process group exists);
* with the adaptive learning-rate schedule, the KL divergence is averaged over the ranks
  and rank 0's new rate is broadcast.

rsl-rl-lib's runner only knows NCCL on ``cuda:<LOCAL_RANK>``; ``distributed_runner`` adds
the CPU case (the gloo backend) and leaves CUDA to rsl-rl. ``weight_spread`` checks the
result: the largest difference of any weight or normaliser statistic between the ranks
(0 when they are in step).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import torch

RANK_SEED_STRIDE = 1_000_003  # env seed of rank r: seed + r * stride (disjoint streams)


@dataclass(frozen=True)
class World:
    """This process's place in the job: ``rank`` of ``size`` processes, ``local_rank`` on
    its machine (from torchrun's ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``)."""

    rank: int = 0
    size: int = 1
    local_rank: int = 0

    @staticmethod
    def from_env() -> World:
        """Read torchrun's variables; a plain ``python -m`` run is rank 0 of 1. A value
        that is not an integer, or a rank outside ``[0, size)``, raises ``ValueError``
        naming the variable."""
        values = {}
        for name, default in (("RANK", 0), ("WORLD_SIZE", 1), ("LOCAL_RANK", 0)):
            raw = os.environ.get(name, str(default))
            try:
                values[name] = int(raw)
            except ValueError:
                raise ValueError(f"{name} must be an integer, got {raw!r}") from None
        world = World(values["RANK"], values["WORLD_SIZE"], values["LOCAL_RANK"])
        if world.size < 1:
            raise ValueError(f"WORLD_SIZE must be >= 1, got {world.size}")
        for name, v in (("RANK", world.rank), ("LOCAL_RANK", world.local_rank)):
            if not 0 <= v < world.size:
                raise ValueError(f"{name} must be in [0, WORLD_SIZE={world.size}), got {v}")
        return world

    @property
    def distributed(self) -> bool:
        return self.size > 1

    @property
    def is_main(self) -> bool:
        """Rank 0: the one process that writes checkpoints, logs and progress."""
        return self.rank == 0

    def device(self, kind: str) -> str:
        """The torch device of this rank: ``"cpu"``, or ``"cuda:<local_rank>"``."""
        if kind == "cpu":
            return "cpu"
        if kind == "cuda":
            return f"cuda:{self.local_rank}"
        raise ValueError(f"device must be 'cpu' or 'cuda', got {kind!r}")

    def seed_of(self, seed: int) -> int:
        """The env seed of this rank for a run seeded ``seed``."""
        return seed + self.rank * RANK_SEED_STRIDE


def distributed_runner(base: type) -> type:
    """``base`` (an rsl-rl ``OnPolicyRunner`` or a subclass) with its process-group set-up
    extended to the CPU: on a CPU device with ``WORLD_SIZE`` > 1 it joins a gloo group and
    fills the ``multi_gpu`` config the algorithms read; on CUDA, or alone, it is rsl-rl's
    own."""

    class Runner(base):  # type: ignore[valid-type, misc]
        def _configure_multi_gpu(self) -> None:
            if not str(self.device).startswith("cpu"):
                return super()._configure_multi_gpu()
            world = World.from_env()
            self.gpu_world_size, self.is_distributed = world.size, world.distributed
            self.gpu_local_rank, self.gpu_global_rank = world.local_rank, world.rank
            if not world.distributed:
                self.cfg["multi_gpu"] = None
                return None
            self.cfg["multi_gpu"] = {
                "global_rank": world.rank,
                "local_rank": world.local_rank,
                "world_size": world.size,
            }
            if not torch.distributed.is_initialized():
                torch.distributed.init_process_group(
                    backend="gloo", rank=world.rank, world_size=world.size
                )
            return None

    Runner.__name__ = Runner.__qualname__ = f"Distributed{base.__name__}"
    return Runner


def _flat_state(modules: list[torch.nn.Module]) -> torch.Tensor:
    """Every floating-point tensor of the modules' state dicts (weights and normaliser
    statistics), concatenated into one CPU vector."""
    parts = [
        t.detach().reshape(-1).to("cpu", torch.float64)
        for m in modules
        for t in m.state_dict().values()
        if torch.is_floating_point(t)
    ]
    return torch.cat(parts) if parts else torch.zeros(0, dtype=torch.float64)


def weight_spread(modules: list[torch.nn.Module]) -> float:
    """max over elements of (max over ranks - min over ranks) of the modules' state: 0.0
    when all ranks hold the same weights and normaliser statistics. A collective call:
    every rank must make it. Alone, 0.0."""
    if not (torch.distributed.is_available() and torch.distributed.is_initialized()):
        return 0.0
    flat = _flat_state(modules)
    hi, lo = flat.clone(), flat.clone()
    torch.distributed.all_reduce(hi, op=torch.distributed.ReduceOp.MAX)
    torch.distributed.all_reduce(lo, op=torch.distributed.ReduceOp.MIN)
    return float((hi - lo).abs().max()) if flat.numel() else 0.0


def gather_floats(value: float) -> list[float]:
    """``value`` of every rank, in rank order (a collective call; alone, ``[value]``)."""
    if not (torch.distributed.is_available() and torch.distributed.is_initialized()):
        return [value]
    out = [torch.zeros(1, dtype=torch.float64) for _ in range(torch.distributed.get_world_size())]
    torch.distributed.all_gather(out, torch.tensor([value], dtype=torch.float64))
    return [float(t) for t in out]


def agree(flag: bool) -> bool:
    """True on every rank when any rank passes True (a collective call; alone, ``flag``):
    a stop that one rank decides (wall-clock limit, a signal) is taken by all at the same
    iteration, so no rank waits in a collective for one that left."""
    if not (torch.distributed.is_available() and torch.distributed.is_initialized()):
        return flag
    t = torch.tensor([1 if flag else 0], dtype=torch.int32)
    torch.distributed.all_reduce(t, op=torch.distributed.ReduceOp.MAX)
    return bool(t.item())


def shutdown() -> None:
    """Leave the process group, when there is one."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()


def modules_of(alg: Any) -> list[torch.nn.Module]:
    """The trained modules of an rsl-rl algorithm: PPO's actor and critic, or a
    distillation's student."""
    names = ("actor", "critic") if hasattr(alg, "critic") else ("student",)
    return [getattr(alg, n) for n in names if isinstance(getattr(alg, n, None), torch.nn.Module)]
