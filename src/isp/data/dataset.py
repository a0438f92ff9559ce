"""Training samples: windows over decoded episodes, the episode split and the fitted normaliser.

An item (world units; the policy normalises)::

    {"obs": {"image": (T, 3, H, W) uint8 full resolution, "eef_pos": (T, 3) f32,
             "eef_quat": (T, 4) f32 xyzw, "gripper_qpos": (T, 2) f32},
     "action": (horizon, 10) f32, "action_is_pad": (horizon,) bool, "obs_is_pad": (T,) bool}

Random augmentation of item i uses uniforms hashed from (seed, epoch, i)
(:func:`isp.data.augment.sample_uniforms`), so a sample depends only on (seed, epoch, index),
whatever batch or worker draws it and whether the run was resumed.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset, default_collate

from isp.data.augment import color_jitter, draw_z_angles, rotate_sample, sample_uniforms
from isp.data.config import DataConfig
from isp.data.sequence import sample_windows
from isp.data.store import EpisodeStore, load_store
from isp.errors import DatasetError
from isp.geometry.normalization import PositionNormalizer

# rotation statistics: one row per DataLoader worker (row 0: the main process), no locking needed
_STAT_ROWS = 65


class SequenceDataset(Dataset):
    """Windows over the episodes ``episodes`` (positions in ``store``) of an :class:`EpisodeStore`.

    Args:
        store: decoded frames.
        episodes: which episodes of the store this dataset uses (split by episode).
        config: horizons, padding and augmentation settings.
        normalizer: the fitted position normaliser (its bound drives the rotation redraws).
        train: apply the configured augmentations (off for validation).
    """

    def __init__(
        self, store: EpisodeStore, episodes: np.ndarray, config: DataConfig, normalizer: PositionNormalizer, train: bool
    ):
        self.store = store
        self.config = config
        self.normalizer = normalizer
        self.train = train
        self.episodes = np.asarray(episodes, np.int64)
        self.seed = int(config.seed)
        self.epoch = 0
        self.T = config.n_obs_steps
        self.horizon = config.horizon
        self._ep_start = store.episode_starts[self.episodes]
        self._ep_length = store.episode_lengths[self.episodes]
        if len(self.episodes):
            names = [store.demo_names[e] for e in self.episodes]
            self._episode, self._start = sample_windows(
                self._ep_length, self.T, self.horizon, config.resolved_pad_after, names, store.source
            )
        else:
            self._episode = self._start = np.zeros(0, np.int64)
        self._offsets = np.arange(self.horizon)
        self._center = np.asarray(normalizer.center, np.float64)
        self._rotation_stats = torch.zeros(_STAT_ROWS, 2, dtype=torch.int64).share_memory_()

    @property
    def demo_names(self) -> list[str]:
        return [self.store.demo_names[e] for e in self.episodes]

    def __len__(self) -> int:
        return len(self._episode)

    def window_starts(self, indices: np.ndarray) -> np.ndarray:
        """(N,) the step of each window's first observation in its episode (negative: padded start)."""
        return self._start[np.asarray(indices, np.int64)]

    def set_epoch(self, epoch: int) -> None:
        """Epoch of the augmentation randomness (call before iterating; the DataLoader does it)."""
        self.epoch = int(epoch)

    def set_seed(self, seed: int) -> None:
        self.seed = int(seed)

    def rotation_stats(self) -> dict[str, int]:
        """How many samples were rotated and how many kept unrotated because no angle fitted [-1, 1]."""
        rotated, kept = self._rotation_stats.sum(0).tolist()
        return {"rotated": int(rotated), "unrotated_fallbacks": int(kept)}

    def windows(self, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B,) sample indices -> (B, horizon) frame indices into the store (clipped at the episode
        ends) and (B, horizon) pad mask."""
        indices = np.asarray(indices, np.int64)
        if len(indices) and (indices.min() < 0 or indices.max() >= len(self)):
            bad = indices[(indices < 0) | (indices >= len(self))][0]
            raise IndexError(f"sample index {bad} out of range for {len(self)} samples")
        e = self._episode[indices]
        steps = self._start[indices, None] + self._offsets
        length = self._ep_length[e, None]
        is_pad = (steps < 0) | (steps >= length)
        return self._ep_start[e, None] + np.clip(steps, 0, length - 1), is_pad

    def __getitem__(self, index: int) -> dict:
        return self.__getitems__([index])[0]

    def __getitems__(self, indices: list[int]) -> SampleBatch:
        """Samples ``indices`` (the DataLoader fetches a whole batch this way): one gather per array
        and one batched rotation for the batch."""
        frames, is_pad = self.windows(indices)
        arrays = self.store.arrays
        obs_frames = frames[:, : self.T]
        obs = {"image": _gather(arrays["image"], obs_frames)}
        obs.update({key: torch.from_numpy(arrays[key][obs_frames]) for key in ("eef_pos", "eef_quat", "gripper_qpos")})
        action = torch.from_numpy(arrays["action"][frames])
        if self.train and (self.config.rotation_augmentation or self.config.color_jitter):
            obs, action = self._augment(indices, obs, action)
        action_is_pad = torch.from_numpy(is_pad)
        return SampleBatch(
            {
                "obs": obs,
                "action": action,
                "action_is_pad": action_is_pad,
                "obs_is_pad": action_is_pad[:, : self.T].contiguous(),
            }
        )

    def _augment(
        self, indices, obs: dict[str, torch.Tensor], action: torch.Tensor
    ) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """Randomness of sample i from (seed, epoch, i); the rotation is applied to the batch at once.

        Uniform columns per sample: ``rotation_max_tries`` candidate angles, then 3 jitter factors.
        """
        c = self.config
        tries = c.rotation_max_tries
        u = sample_uniforms(self.seed, self.epoch, np.asarray(indices), tries + 3)
        obs = dict(obs)
        if c.rotation_augmentation:
            offsets = (
                np.concatenate([obs["eef_pos"].numpy(), action[:, :, :3].numpy()], 1).astype(np.float64) - self._center
            )
            angles = draw_z_angles(u[:, :tries], offsets, self.normalizer.scale)
            chosen = np.flatnonzero(~np.isnan(angles))
            self._count_rotations(len(chosen), len(angles) - len(chosen))
            if len(chosen) == len(angles):
                part, action = rotate_sample(obs, action, torch.from_numpy(angles), self.normalizer.center)
                obs.update(part)
            elif len(chosen):
                which = torch.from_numpy(chosen)
                part = {key: obs[key][which] for key in ("eef_pos", "eef_quat")}
                part, rotated = rotate_sample(
                    part, action[which], torch.from_numpy(angles[chosen]), self.normalizer.center
                )
                for key in part:
                    obs[key] = obs[key].index_copy(0, which, part[key])
                action = action.index_copy(0, which, rotated)
        if c.color_jitter:
            amplitude = np.array([c.jitter_brightness, c.jitter_contrast, c.jitter_saturation])
            factors = 1.0 + amplitude * (2.0 * u[:, tries : tries + 3] - 1.0)
            obs["image"] = _shared(color_jitter(obs["image"].numpy(), factors))
        return obs, action

    def _count_rotations(self, rotated: int, kept: int) -> None:
        info = torch.utils.data.get_worker_info()
        row = 0 if info is None else 1 + info.id % (_STAT_ROWS - 1)
        self._rotation_stats[row, 0] += rotated
        self._rotation_stats[row, 1] += kept


class SampleBatch(Sequence):
    """The samples of one fetch, held as batched tensors (B, ...); indexing gives one sample's dict.

    :func:`collate` hands ``batched`` over as the batch without re-stacking; any other collate
    function sees an ordinary sequence of sample dicts.
    """

    def __init__(self, batched: dict):
        self.batched = batched

    def __len__(self) -> int:
        return int(self.batched["action"].shape[0])

    def __getitem__(self, b: int) -> dict:
        if not -len(self) <= b < len(self):
            raise IndexError(b)
        return _index(self.batched, b)


def _shared_empty(shape: tuple[int, ...], dtype: np.dtype) -> torch.Tensor | None:
    """In a DataLoader worker: an uninitialised tensor in shared memory (None in the main process).

    A batch tensor that already lives in shared memory is handed to the main process without a
    copy; torch's fallback for numpy-owned memory is several times slower for image batches.
    """
    if torch.utils.data.get_worker_info() is None:
        return None
    storage = torch.UntypedStorage._new_shared(int(np.prod(shape)) * np.dtype(dtype).itemsize)
    return torch.empty(0, dtype=torch.from_numpy(np.empty(0, dtype)).dtype).set_(storage).view(shape)


def _gather(array: np.ndarray, index: np.ndarray) -> torch.Tensor:
    """``array[index]`` as a tensor (written straight into shared memory in a worker)."""
    out = _shared_empty(index.shape + array.shape[1:], array.dtype)
    if out is None:
        return torch.from_numpy(array[index])
    np.take(array, index, axis=0, out=out.numpy())
    return out


def _shared(array: np.ndarray) -> torch.Tensor:
    """``array`` as a tensor (copied into shared memory in a worker)."""
    out = _shared_empty(array.shape, array.dtype)
    if out is None:
        return torch.from_numpy(array)
    np.copyto(out.numpy(), array)
    return out


def _index(tree, b: int):
    return {k: _index(v, b) for k, v in tree.items()} if isinstance(tree, dict) else tree[b]


def collate(samples) -> dict:
    """Batch a :class:`SampleBatch` as is; anything else with torch's default collate."""
    if isinstance(samples, SampleBatch):
        return samples.batched
    return default_collate(samples)


def split_episodes(n_episodes: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded split by episode -> (train, val) sorted episode positions; val gets ``round(f * E)``, at least one if f > 0."""
    n_val = int(round(val_fraction * n_episodes))
    if val_fraction > 0:
        n_val = max(n_val, 1)
    if n_val >= n_episodes:
        raise DatasetError(f"val_fraction {val_fraction} leaves no training episode out of {n_episodes}")
    order = np.random.default_rng(seed).permutation(n_episodes)
    return np.sort(order[n_val:]), np.sort(order[:n_val])


def fit_normalizer(store: EpisodeStore, episodes: np.ndarray, center: tuple[float, float, float]) -> PositionNormalizer:
    """``PositionNormalizer(center, s)`` with ``s = max |p - c|`` over every coordinate of the eef and
    action positions of ``episodes``, so normalised positions lie in [-1, 1]."""
    c = np.asarray(center, np.float64)
    scale = 0.0
    for start, length in zip(store.episode_starts[episodes], store.episode_lengths[episodes]):
        for key, cols in (("eef_pos", slice(None)), ("action", slice(0, 3))):
            values = np.asarray(store.arrays[key][start : start + length, cols], np.float64)
            scale = max(scale, float(np.abs(values - c).max()))
    if not scale > 0:
        raise DatasetError(
            f"{store.source}: every position equals the workspace centre {tuple(center)}; cannot fit a scale"
        )
    return PositionNormalizer(center=tuple(float(v) for v in c), scale=scale)


def build_datasets(config: DataConfig) -> tuple[SequenceDataset, SequenceDataset, PositionNormalizer]:
    """Decode ``config.path``, split by episode, fit the normaliser on the training episodes.

    Returns (train dataset with the configured augmentations, validation dataset without, normaliser).
    """
    store = load_store(config)
    train_eps, val_eps = split_episodes(len(store.demo_names), config.val_fraction, config.split_seed)
    normalizer = fit_normalizer(store, train_eps, config.workspace_center)
    train = SequenceDataset(store, train_eps, config, normalizer, train=True)
    val = SequenceDataset(store, val_eps, config, normalizer, train=False)
    return train, val, normalizer
