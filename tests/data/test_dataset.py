"""Sequence windows, padding masks, the episode split, the normaliser, the cache and the batch layout."""

from __future__ import annotations

import os
import pickle

import h5py
import numpy as np
import pytest
import torch

from isp.data import DataConfig, build_datasets, make_dataloader
from isp.data.store import load_store
from isp.errors import ConfigError, DatasetError
from isp.geometry.normalization import normalize_action, normalize_positions
from isp.policies.base import Policy
from isp.policies.config import PolicyConfig


def _demo(path, name):
    with h5py.File(path, "r") as f:
        d = f[f"data/{name}"]
        return {
            "image": d["obs/robot0_eye_in_hand_image"][()],
            "eef_pos": d["obs/robot0_eef_pos"][()],
            "eef_quat": d["obs/robot0_eef_quat"][()],
            "gripper_qpos": d["obs/robot0_gripper_qpos"][()],
            "action": d["actions_10d"][()],
        }


def test_item_layout_and_values(make_file):
    path = make_file(n_demos=2, length=25)
    train, val, _ = build_datasets(DataConfig(path=path))
    assert len(val) == 0 and train.demo_names == ["demo_0", "demo_1"]
    item = train[5]
    obs = item["obs"]
    assert obs["image"].shape == (2, 3, 12, 12) and obs["image"].dtype == torch.uint8
    assert obs["eef_pos"].shape == (2, 3) and obs["eef_pos"].dtype == torch.float32
    assert obs["eef_quat"].shape == (2, 4) and obs["gripper_qpos"].shape == (2, 2)
    assert item["action"].shape == (16, 10) and item["action"].dtype == torch.float32
    assert item["action_is_pad"].shape == (16,) and item["action_is_pad"].dtype == torch.bool
    assert item["obs_is_pad"].shape == (2,) and item["obs_is_pad"].dtype == torch.bool
    # sample 5 of demo_0 is the window starting at step 5 - (T - 1) = 4: obs steps 4, 5, actions 4..19
    demo = _demo(path, "demo_0")
    np.testing.assert_array_equal(obs["image"].numpy(), demo["image"][4:6].transpose(0, 3, 1, 2))
    np.testing.assert_array_equal(obs["eef_pos"].numpy(), demo["eef_pos"][4:6].astype(np.float32))
    np.testing.assert_array_equal(obs["eef_quat"].numpy(), demo["eef_quat"][4:6].astype(np.float32))
    np.testing.assert_array_equal(item["action"].numpy(), demo["action"][4:20].astype(np.float32))
    assert not item["action_is_pad"].any() and not item["obs_is_pad"].any()


@pytest.mark.parametrize("n_obs_steps, pad_after", [(2, None), (1, None), (2, 0), (3, 5)])
def test_padding_at_both_ends(make_file, n_obs_steps, pad_after):
    length, horizon = 24, 16
    path = make_file(n_demos=2, length=length)
    config = DataConfig(path=path, n_obs_steps=n_obs_steps, pad_after=pad_after)
    train, _, _ = build_datasets(config)
    after = config.resolved_pad_after
    per_episode = length - horizon + after + n_obs_steps
    assert len(train) == 2 * per_episode
    demo = _demo(path, "demo_1")
    first, last = train[per_episode], train[2 * per_episode - 1]
    before = n_obs_steps - 1
    # start of demo_1: the first T - 1 observations and actions repeat step 0
    assert first["obs_is_pad"].tolist() == [True] * before + [False]
    assert first["action_is_pad"].tolist() == [True] * before + [False] * (horizon - before)
    np.testing.assert_array_equal(
        first["obs"]["eef_pos"].numpy(), np.repeat(demo["eef_pos"][:1], n_obs_steps, 0).astype(np.float32)
    )
    expected = np.concatenate([np.repeat(demo["action"][:1], before, 0), demo["action"][: horizon - before]])
    np.testing.assert_array_equal(first["action"].numpy(), expected.astype(np.float32))
    # end of demo_1: the last pad_after actions repeat the last step; observations are never padded here
    assert last["action_is_pad"].tolist() == [False] * (horizon - after) + [True] * after
    assert not last["obs_is_pad"].any()
    tail = demo["action"][length - (horizon - after) :]
    expected = np.concatenate([tail, np.repeat(demo["action"][-1:], after, 0)])
    np.testing.assert_array_equal(last["action"].numpy(), expected.astype(np.float32))
    # the current step (last observation) of the last sample is the demo's step L - 1 - (horizon - T - pad_after)
    t = length - 1 - (horizon - n_obs_steps - after)
    np.testing.assert_array_equal(last["obs"]["eef_pos"][-1].numpy(), demo["eef_pos"][t].astype(np.float32))
    # alignment: action index T - 1 is the action of the current step
    np.testing.assert_array_equal(last["action"][n_obs_steps - 1].numpy(), demo["action"][t].astype(np.float32))


def test_short_demo_is_an_error_not_dropped(make_file):
    path = make_file(n_demos=3, length=20)
    with h5py.File(path, "a") as f:  # cut demo_1 to 7 steps: one short of the 8 a window needs
        demo = f["data/demo_1"]
        for key in ("actions", "actions_10d", "states", "rewards", "dones", *(f"obs/{k}" for k in demo["obs"])):
            value = demo[key][()][:7]
            del demo[key]
            demo.create_dataset(key, data=value)
        demo.attrs["num_samples"] = 7
    with pytest.raises(DatasetError, match=r"demo_1: 7 steps, too short for one sample \(needs >= 8"):
        build_datasets(DataConfig(path=path))
    train, _, _ = build_datasets(DataConfig(path=path, pad_after=8))  # more end padding fits it
    assert train.demo_names == ["demo_0", "demo_1", "demo_2"]
    with pytest.raises(ConfigError, match="pad_after"):
        DataConfig(path=path, pad_after=15)


def test_split_by_episode_and_normaliser(make_file):
    path = make_file(n_demos=10)
    config = DataConfig(path=path, val_fraction=0.2, split_seed=3)
    train, val, normalizer = build_datasets(config)
    assert len(val.demo_names) == 2 and len(train.demo_names) == 8
    assert set(train.demo_names).isdisjoint(val.demo_names)
    assert set(train.demo_names) | set(val.demo_names) == {f"demo_{i}" for i in range(10)}
    again, val_again, _ = build_datasets(config)
    assert val_again.demo_names == val.demo_names
    other = build_datasets(config.replace(split_seed=4))[1]
    assert other.demo_names != val.demo_names
    # normaliser: centre = workspace centre, one scale, training positions fill [-1, 1] exactly
    assert normalizer.center == (0.0, 0.0, 0.8)
    center, scale = (
        torch.tensor(normalizer.center, dtype=torch.float64),
        torch.tensor(normalizer.scale, dtype=torch.float64),
    )
    extremes = []
    for i in range(len(train)):
        item = train[i]
        extremes.append(normalize_positions(item["obs"]["eef_pos"].double(), center, scale).abs().max())
        extremes.append(normalize_action(item["action"].double(), center, scale)[:, :3].abs().max())
    assert max(extremes) == pytest.approx(1.0, abs=1e-9)
    store = train.store
    frames = np.concatenate(
        [
            np.arange(s, s + n)
            for s, n in zip(store.episode_starts[train.episodes], store.episode_lengths[train.episodes])
        ]
    )
    positions = np.concatenate([store.arrays["eef_pos"][frames], store.arrays["action"][frames, :3]]).astype(np.float64)
    assert np.abs(positions - np.array([0, 0, 0.8])).max() == pytest.approx(normalizer.scale, rel=0, abs=0)


def test_first_n_demos_and_mask(make_file):
    path = make_file(n_demos=12, valid_fraction=0.25)
    train, _, _ = build_datasets(DataConfig(path=path, n_demos=3))
    assert train.demo_names == ["demo_0", "demo_1", "demo_2"]
    train, _, _ = build_datasets(DataConfig(path=path, filter_key="valid"))
    assert train.demo_names == ["demo_9", "demo_10", "demo_11"]  # demo order, not string order
    train, _, _ = build_datasets(DataConfig(path=path, filter_key="train", n_demos=2))
    assert train.demo_names == ["demo_0", "demo_1"]


def test_memory_mapped_cache_matches_and_is_keyed_by_file(make_file, tmp_path):
    path = make_file(n_demos=3)
    memory, _, _ = build_datasets(DataConfig(path=path))
    cached, _, _ = build_datasets(DataConfig(path=path, cache_dir=tmp_path / "cache"))
    assert isinstance(cached.store.arrays["image"], np.memmap)
    for i in (0, 7, len(memory) - 1):
        a, b = memory[i], cached[i]
        for key in a["obs"]:
            assert torch.equal(a["obs"][key], b["obs"][key])
        assert torch.equal(a["action"], b["action"])
    entries = sorted(os.listdir(tmp_path / "cache"))
    assert len(entries) == 1
    build_datasets(DataConfig(path=path, cache_dir=tmp_path / "cache"))
    assert sorted(os.listdir(tmp_path / "cache")) == entries  # reused
    build_datasets(DataConfig(path=path, cache_dir=tmp_path / "cache", n_demos=2))
    assert len(os.listdir(tmp_path / "cache")) == 2  # other content, other key
    with h5py.File(path, "a") as f:
        value = f["data/demo_0/obs/robot0_eef_pos"][()]
        value[0, 0] += 0.01
        f["data/demo_0/obs/robot0_eef_pos"][...] = value
    os.utime(path, ns=(os.stat(path).st_atime_ns, os.stat(path).st_mtime_ns + 10**9))
    changed, _, _ = build_datasets(DataConfig(path=path, cache_dir=tmp_path / "cache"))
    assert len(os.listdir(tmp_path / "cache")) == 3
    assert changed.store.arrays["eef_pos"][0, 0] == pytest.approx(memory.store.arrays["eef_pos"][0, 0] + 0.01, abs=1e-6)
    # a memory-mapped store pickles as its path (DataLoader workers reopen it), not its data
    assert len(pickle.dumps(cached.store)) < 10_000
    assert np.array_equal(pickle.loads(pickle.dumps(cached.store)).arrays["image"], cached.store.arrays["image"])


def test_store_is_decoded_once_into_compact_arrays(make_file):
    path = make_file(n_demos=2, length=20)
    store = load_store(DataConfig(path=path))
    assert store.arrays["image"].shape == (40, 3, 12, 12) and store.arrays["image"].dtype == np.uint8
    assert all(store.arrays[k].dtype == np.float32 for k in ("eef_pos", "eef_quat", "gripper_qpos", "action"))
    assert store.episode_ends.tolist() == [20, 40]


def test_batch_matches_the_policy_api(make_file):
    path = make_file(n_demos=2)
    train, _, normalizer = build_datasets(DataConfig(path=path, rotation_augmentation=True))
    batch = next(iter(make_dataloader(train, batch_size=5, seed=0)))
    assert batch["obs"]["image"].shape == (5, 2, 3, 12, 12)
    assert (
        batch["action"].shape == (5, 16, 10)
        and batch["action_is_pad"].shape == (5, 16)
        and batch["obs_is_pad"].shape == (5, 2)
    )
    policy = Policy(PolicyConfig(n_obs_steps=2, horizon=16, image_shape=(3, 10, 10)))
    policy.set_normalizer(normalizer)
    obs = policy.normalize_obs(batch["obs"])  # raises on any layout mismatch
    assert obs["image"].shape == (5, 2, 3, 10, 10) and obs["image"].max() <= 1.0
    assert obs["eef_pos"].abs().max() <= 1.0 + 1e-6
    assert policy.normalize_action(batch["action"])[..., :3].abs().max() <= 1.0 + 1e-6


def test_obs_key_mapping(make_file):
    path = make_file(n_demos=2)
    with h5py.File(path, "a") as f:
        for name in ("demo_0", "demo_1"):
            f.move(f"data/{name}/obs/robot0_eye_in_hand_image", f"data/{name}/obs/wrist_rgb")
    with pytest.raises(DatasetError, match="robot0_eye_in_hand_image: missing key"):
        build_datasets(DataConfig(path=path))
    keys = dict(DataConfig().obs_keys, image="wrist_rgb")
    train, _, _ = build_datasets(DataConfig(path=path, obs_keys=keys))
    assert train[0]["obs"]["image"].shape == (2, 3, 12, 12)
    with pytest.raises(ConfigError, match="obs_keys"):
        DataConfig(obs_keys={"image": "x"})
