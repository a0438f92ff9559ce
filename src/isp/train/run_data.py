"""The data of a training run: its datasets, split by episode, and their loaders.

The training loader's batches depend on (seed, epoch) alone and are split over the data-parallel
processes; the validation loader reads the validation windows in a fixed order, each process a
strided share of them.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch
from torch.utils.data import DataLoader, Dataset, DistributedSampler, Subset

from isp.errors import ConfigError
from isp.train import distributed as dist_utils
from isp.train.config import TrainConfig

if TYPE_CHECKING:
    from isp.data import DataConfig, SequenceDataset
    from isp.geometry.normalization import PositionNormalizer


@dataclass
class RunData:
    """The training windows (augmented as configured), the validation windows (unaugmented) and
    the position normaliser fitted on the training episodes."""

    train: SequenceDataset
    val: SequenceDataset | None
    normalizer: PositionNormalizer

    @property
    def n_demos(self) -> int:
        return len(self.train.episodes) + (len(self.val.episodes) if self.val is not None else 0)

    @property
    def n_val(self) -> int:
        return len(self.val) if self.val is not None else 0

    def unaugmented_train(self) -> SequenceDataset:
        """The windows of the training episodes without augmentation (the same store, no copy)."""
        from isp.data import SequenceDataset

        return SequenceDataset(self.train.store, self.train.episodes, self.train.config, self.normalizer, train=False)


def load_run_data(config: DataConfig, ctx: dist_utils.DistContext, say: Callable[[str], None]) -> RunData:
    """Decode the dataset of ``config`` (rank 0 first, so that a dataset cache is written once and
    then read by the other processes) and split it; ConfigError when it yields no training window."""
    from isp.data import build_datasets

    t = time.perf_counter()
    say(f"[train] loading dataset {config.path} (decoding images; large files take a while) ...")
    data = RunData(*build_datasets(config)) if ctx.is_main else None
    dist_utils.barrier(ctx)
    if data is None:
        data = RunData(*build_datasets(config))
    if len(data.train) == 0:
        raise ConfigError(f"{config.path}: no training windows (demos too short for horizon {config.horizon}?)")
    say(
        f"[train] dataset ready in {time.perf_counter() - t:.1f} s: {len(data.train)} training windows from "
        f"{data.n_demos} demos, {data.n_val} validation windows; normaliser centre {tuple(round(c, 3) for c in data.normalizer.center)}, "
        f"scale {data.normalizer.scale:.4f} m"
    )
    convention, why = data.train.store.image_convention
    say(f"[train] images stored {'upright' if convention == 'opencv' else 'upside down (flipped upright)'}: {why}")
    return data


def resolve_num_workers(num_workers: int | None, cores: int | None = None) -> int:
    """``train.num_workers``: as given, or for None min(4, cores - 1) with ``cores`` the CPUs this
    process may run on (its affinity, as PyTorch's excessive-worker warning counts them): 0 on one
    core, 1 on two, 4 from five on."""
    if num_workers is not None:
        return num_workers
    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(0, min(4, cores - 1))


def make_train_loader(
    dataset: Dataset, batch: int, train: TrainConfig, ctx: dist_utils.DistContext, device: torch.device
) -> DataLoader:
    """Batches that depend on (seed, epoch) only (``loader.set_epoch``), split over processes.

    Each process takes every W-th index of one shared per-epoch permutation, so a global batch
    holds the same windows, with the same augmentation (drawn from (seed, epoch, index)), whatever
    the number of processes.
    """
    from isp.data import make_dataloader

    sampler = DistributedSampler(dataset, num_replicas=ctx.world_size, rank=ctx.rank, shuffle=True, seed=train.seed)
    return make_dataloader(
        dataset,
        batch_size=batch,
        sampler=sampler,
        num_workers=resolve_num_workers(train.num_workers),
        seed=train.seed,
        pin_memory=device.type == "cuda",
    )


def make_val_loader(
    dataset: SequenceDataset | None, batch: int, train: TrainConfig, ctx: dist_utils.DistContext
) -> DataLoader | None:
    """This process's share of the validation windows (every W-th); None without windows or with
    ``train.val_every = 0``."""
    if dataset is None or len(dataset) == 0 or train.val_every == 0:
        return None
    share = Subset(dataset, range(ctx.rank, len(dataset), ctx.world_size))
    return make_eval_loader(share, batch, resolve_num_workers(train.num_workers), train.seed)


def make_eval_loader(dataset: Dataset, batch: int, num_workers: int, seed: int) -> DataLoader:
    """Fixed-order loader of the validation windows."""
    from isp.data import make_dataloader

    return make_dataloader(dataset, batch_size=batch, shuffle=False, num_workers=num_workers, seed=seed)


def to_device(batch: Any, device: torch.device) -> Any:
    """``batch`` (a tensor or a nested dict of them) on ``device``; other leaves as they are."""
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, dict):
        return {k: to_device(v, device) for k, v in batch.items()}
    return batch


def dataset_env_name(path: str | os.PathLike) -> str | None:
    """``env_name`` of the dataset's robomimic ``env_args`` (None when the dataset has none)."""
    from isp.data.source import dataset_env_args

    env_args = dataset_env_args(path)
    return None if env_args is None else env_args.get("env_name")
