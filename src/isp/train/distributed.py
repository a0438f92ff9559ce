"""Data-parallel training with ``torch.distributed``, launched by ``torchrun``.

``torchrun --nproc_per_node W -m isp.train ...`` (or ``torchrun ... $(which isp) train ...``) sets
``RANK``, ``LOCAL_RANK``, ``WORLD_SIZE``, ``MASTER_ADDR`` and ``MASTER_PORT``; :func:`setup`
reads them and joins the process group (NCCL on CUDA, gloo on the CPU). Without them the run is a
single process and every helper here is a no-op. Rank 0 alone writes logs and checkpoints and
runs the simulator; the others wait at barriers.

Semantics: ``train.batch_size`` is the GLOBAL batch. Each of the W processes takes
``batch_size / W`` windows of a shared, per-epoch shuffled order (a ``DistributedSampler``
seeded by ``train.seed``), gradients are averaged by DDP, so one optimiser step sees the same
number of samples, with the same learning rate and the same number of steps per epoch, as a
single process with the full batch.
"""

from __future__ import annotations

import datetime
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from isp.errors import ConfigError


@dataclass(frozen=True)
class DistContext:
    rank: int = 0
    local_rank: int = 0
    world_size: int = 1

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def launched_by_torchrun() -> bool:
    return "WORLD_SIZE" in os.environ and "RANK" in os.environ


def setup(device: torch.device) -> DistContext:
    """Join the process group when launched by torchrun (W > 1); otherwise a single-process context."""
    if not launched_by_torchrun():
        return DistContext()
    world = int(os.environ["WORLD_SIZE"])
    rank = int(os.environ["RANK"])
    local = int(os.environ.get("LOCAL_RANK", rank))
    if world == 1:
        return DistContext(rank=0, local_rank=local, world_size=1)
    if device.type == "cuda":
        torch.cuda.set_device(local)
    backend = "nccl" if device.type == "cuda" else "gloo"
    if not dist.is_initialized():
        dist.init_process_group(backend=backend, timeout=datetime.timedelta(hours=2))
    return DistContext(rank=rank, local_rank=local, world_size=world)


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``auto`` -> CUDA if available (the process's local GPU under torchrun), else the CPU."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ConfigError(f"device {name!r} requested but CUDA is not available (torch {torch.__version__})")
        if name == "cuda":
            return torch.device("cuda", local_rank if launched_by_torchrun() else torch.cuda.current_device())
    return torch.device(name)


def per_rank_batch(global_batch: int, ctx: DistContext) -> int:
    if global_batch % ctx.world_size:
        raise ConfigError(
            f"train.batch_size {global_batch} is the global batch and must be divisible by the {ctx.world_size} processes"
        )
    return global_batch // ctx.world_size


def barrier(ctx: DistContext) -> None:
    if ctx.enabled:
        dist.barrier()


def all_reduce_sum(values: list[float], ctx: DistContext, device: torch.device) -> list[float]:
    """Element-wise sum over processes (float64)."""
    if not ctx.enabled:
        return list(values)
    tensor = torch.tensor(values, dtype=torch.float64, device=device)
    dist.all_reduce(tensor, op=dist.ReduceOp.SUM)
    return tensor.tolist()


def broadcast_flag(flag: bool, ctx: DistContext, device: torch.device) -> bool:
    """Rank 0's value of ``flag`` on every process (e.g. "the time limit is reached")."""
    if not ctx.enabled:
        return flag
    tensor = torch.tensor([1 if flag else 0], dtype=torch.int64, device=device)
    dist.broadcast(tensor, src=0)
    return bool(tensor.item())


def cleanup(ctx: DistContext) -> None:
    if ctx.enabled and dist.is_initialized():
        dist.destroy_process_group()
