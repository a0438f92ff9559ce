"""A DataLoader whose batches are a function of (seed, epoch): reproducible, and resumable mid-epoch.

* order: :class:`EpochSampler` permutes with a generator seeded by ``(seed, epoch)``;
* augmentation: the dataset draws sample i's randomness from ``(seed, epoch, i)``;
* worker seeds: the loader's generator is re-seeded from ``(seed, epoch)`` at every epoch, and each
  worker seeds ``random`` and ``numpy`` from its torch seed.

``loader.set_epoch(epoch, start_batch=k)`` before iterating replays epoch ``epoch`` from batch k
(a resumed run gets the batches the killed run would have seen). Without ``set_epoch`` each new
iteration moves to the next epoch. A ``DistributedSampler`` passed in gets ``set_epoch`` too.
"""

from __future__ import annotations

import random
from collections.abc import Iterator

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from isp.data.dataset import collate


def mix_seed(*values: int) -> int:
    """A 63-bit seed from several integers (numpy's SeedSequence hashing)."""
    return int(np.random.SeedSequence([int(v) for v in values]).generate_state(1, np.uint64)[0] >> np.uint64(1))


class EpochSampler(Sampler[int]):
    """Indices 0..n-1, permuted by ``(seed, epoch)`` when ``shuffle``; skips the first ``start_index``."""

    def __init__(self, n: int, seed: int = 0, shuffle: bool = True):
        self.n = int(n)
        self.seed = int(seed)
        self.shuffle = shuffle
        self.epoch = 0
        self.start_index = 0

    def set_epoch(self, epoch: int, start_index: int = 0) -> None:
        self.epoch = int(epoch)
        self.start_index = int(start_index)

    def order(self) -> torch.Tensor:
        if not self.shuffle:
            return torch.arange(self.n)
        return torch.randperm(self.n, generator=torch.Generator().manual_seed(mix_seed(self.seed, self.epoch)))

    def __iter__(self) -> Iterator[int]:
        return iter(self.order()[self.start_index :].tolist())

    def __len__(self) -> int:
        return max(self.n - self.start_index, 0)


def _seed_worker(worker_id: int) -> None:
    seed = torch.initial_seed() % 2**32
    np.random.seed(seed)
    random.seed(seed)


class EpochDataLoader(DataLoader):
    """DataLoader with :meth:`set_epoch`; see the module docstring."""

    def __init__(self, *args, seed: int = 0, **kwargs):
        super().__init__(*args, **kwargs)
        self.seed = int(seed)
        self.epoch = -1
        self._epoch_pending = False
        self.set_epoch(0)

    def set_epoch(self, epoch: int, start_batch: int = 0) -> None:
        """Make the next iteration epoch ``epoch``, starting at batch ``start_batch``."""
        if start_batch < 0:
            raise ValueError(f"start_batch must be >= 0, got {start_batch}")
        self.epoch = int(epoch)
        sampler = self.sampler
        if start_batch and not isinstance(sampler, EpochSampler):
            raise ValueError(f"start_batch needs the loader's own EpochSampler, not {type(sampler).__name__}")
        if isinstance(sampler, EpochSampler):
            sampler.set_epoch(epoch, start_batch * int(self.batch_size))
        elif hasattr(sampler, "set_epoch"):
            sampler.set_epoch(epoch)
        if hasattr(self.dataset, "set_epoch"):
            self.dataset.set_epoch(epoch)
        self.generator.manual_seed(mix_seed(self.seed, epoch, 1))
        self._epoch_pending = True

    def __iter__(self):
        if not self._epoch_pending:
            self.set_epoch(self.epoch + 1)
        self._epoch_pending = False
        return super().__iter__()


def make_dataloader(
    dataset: Dataset,
    batch_size: int,
    num_workers: int = 0,
    shuffle: bool = True,
    seed: int = 0,
    drop_last: bool = False,
    sampler: Sampler | None = None,
    pin_memory: bool = False,
) -> EpochDataLoader:
    """A reproducible loader over ``dataset`` (its augmentation seed is set to ``seed``).

    ``sampler`` (e.g. ``DistributedSampler``) replaces the built-in :class:`EpochSampler`
    (``shuffle`` is then the sampler's business). Workers are not persistent, so the epoch set on
    the dataset reaches them.
    """
    if hasattr(dataset, "set_seed"):
        dataset.set_seed(seed)
    if sampler is None:
        sampler = EpochSampler(len(dataset), seed=seed, shuffle=shuffle)
    return EpochDataLoader(
        dataset,
        batch_size=batch_size,
        sampler=sampler,
        num_workers=num_workers,
        drop_last=drop_last,
        pin_memory=pin_memory,
        collate_fn=collate,
        worker_init_fn=_seed_worker if num_workers > 0 else None,
        generator=torch.Generator(),
        persistent_workers=False,
        seed=seed,
    )
