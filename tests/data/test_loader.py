"""The DataLoader: batches are a function of (seed, epoch); resumable mid-epoch; workers change nothing."""

from __future__ import annotations

import pytest
import torch
from torch.utils.data import DistributedSampler

from isp.data import DataConfig, EpochSampler, build_datasets, make_dataloader


@pytest.fixture
def train_set(make_file):
    path = make_file(n_demos=3, length=20)
    return build_datasets(DataConfig(path=path, rotation_augmentation=True, color_jitter=True))[0]


def _epoch(loader):
    return [(b["action"].clone(), b["obs"]["image"].clone()) for b in loader]


def _same(a, b):
    return len(a) == len(b) and all(torch.equal(x[0], y[0]) and torch.equal(x[1], y[1]) for x, y in zip(a, b))


def test_seeded_epochs_replay_and_differ(train_set):
    loader = make_dataloader(train_set, batch_size=8, seed=5)
    first = _epoch(loader)
    second = _epoch(loader)  # no set_epoch: the next iteration is the next epoch
    assert not _same(first, second)
    loader.set_epoch(0)
    assert _same(first, _epoch(loader))
    loader.set_epoch(1)
    assert _same(second, _epoch(loader))
    # a fresh loader (a restarted process) with the same seed gives the same batches
    other = make_dataloader(train_set, batch_size=8, seed=5)
    other.set_epoch(1)
    assert _same(second, _epoch(other))
    assert not _same(first, _epoch(make_dataloader(train_set, batch_size=8, seed=6)))


def test_resume_mid_epoch(train_set):
    loader = make_dataloader(train_set, batch_size=8, seed=2, drop_last=True)
    loader.set_epoch(3)
    full = _epoch(loader)
    loader.set_epoch(3, start_batch=2)
    assert len(loader) == len(full) - 2
    assert _same(full[2:], _epoch(loader))


def test_workers_give_the_same_batches_and_leave_the_global_rng_alone(train_set):
    torch.manual_seed(0)
    state = torch.get_rng_state()
    serial = _epoch(make_dataloader(train_set, batch_size=8, seed=1, num_workers=0))
    assert torch.equal(state, torch.get_rng_state())  # the trainer's random stream is not consumed
    parallel_loader = make_dataloader(train_set, batch_size=8, seed=1, num_workers=2)
    assert _same(serial, _epoch(parallel_loader))
    stats = train_set.rotation_stats()
    assert stats["rotated"] + stats["unrotated_fallbacks"] == 2 * len(train_set)  # counted in the workers too


def test_unshuffled_order_and_sampler_length():
    sampler = EpochSampler(10, seed=0, shuffle=False)
    assert list(sampler) == list(range(10))
    sampler.set_epoch(4, start_index=7)
    assert list(sampler) == [7, 8, 9] and len(sampler) == 3
    shuffled = EpochSampler(10, seed=0)
    assert sorted(shuffled) == list(range(10))


def test_distributed_sampler_is_supported(train_set):
    ranks = []
    for rank in range(2):
        sampler = DistributedSampler(train_set, num_replicas=2, rank=rank, shuffle=True, seed=3)
        loader = make_dataloader(train_set, batch_size=4, seed=3, sampler=sampler)
        loader.set_epoch(1)
        assert sampler.epoch == 1
        ranks.append(torch.cat([b["action"] for b in loader]))
    assert ranks[0].shape == ranks[1].shape
    with pytest.raises(ValueError, match="start_batch"):
        loader.set_epoch(1, start_batch=1)


def test_plain_torch_dataloader_gets_the_same_batches(train_set):
    """Other code may build its own DataLoader (default collate, any sampler): same samples."""
    from torch.utils.data import DataLoader

    ours = next(iter(make_dataloader(train_set, batch_size=6, shuffle=False, seed=0)))
    plain = next(iter(DataLoader(train_set, batch_size=6, shuffle=False)))
    for key in ours["obs"]:
        assert torch.equal(ours["obs"][key], plain["obs"][key])
    for key in ("action", "action_is_pad", "obs_is_pad"):
        assert torch.equal(ours[key], plain[key])
