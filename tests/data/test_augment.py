"""Rotation augmentation: exact commutation with normalisation, the [-1, 1] bound, fallbacks,
determinism in (seed, epoch, index); colour jitter."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from isp.data import DataConfig, SequenceDataset, build_datasets
from isp.data.augment import color_jitter, draw_z_angles, rotate_sample, sample_uniforms
from isp.geometry.actions import rotate_action, rotate_observation
from isp.geometry.normalization import PositionNormalizer, normalize_action, normalize_observation
from isp.geometry.rotations import quat_to_matrix, rotation_about_z


def _sample(generator, batch=()):
    quat = torch.randn(*batch, 2, 4, generator=generator, dtype=torch.float64)
    rot = quat_to_matrix(quat)
    action = torch.cat(
        [
            torch.randn(*batch, 16, 3, generator=generator, dtype=torch.float64) * 0.1
            + torch.tensor([0.0, 0.0, 0.9], dtype=torch.float64),
            quat_to_matrix(torch.randn(*batch, 16, 4, generator=generator, dtype=torch.float64))[..., :, :2]
            .transpose(-1, -2)
            .reshape(*batch, 16, 6),
            torch.rand(*batch, 16, 1, generator=generator, dtype=torch.float64),
        ],
        -1,
    )
    obs = {
        "eef_pos": torch.randn(*batch, 2, 3, generator=generator, dtype=torch.float64) * 0.1
        + torch.tensor([0.0, 0.0, 0.9], dtype=torch.float64),
        "eef_quat": quat / quat.norm(dim=-1, keepdim=True),
        "gripper_qpos": torch.rand(*batch, 2, 2, generator=generator, dtype=torch.float64),
    }
    return obs, action, rot


def test_rotation_commutes_exactly_with_normalisation(generator):
    """normalise(g . x) == g . normalise(x), g about c in world units and about 0 in normalised units."""
    obs, action, _ = _sample(generator)
    center = (0.05, -0.02, 0.8)
    c, s = torch.tensor(center, dtype=torch.float64), torch.tensor(0.37, dtype=torch.float64)
    for angle in (0.3, math.pi / 4, 2.0, 5.9):
        rotated_obs, rotated_action = rotate_sample(obs, action, angle, center)
        lhs_obs, lhs_action = normalize_observation(rotated_obs, c, s), normalize_action(rotated_action, c, s)
        g = rotation_about_z(angle)
        rhs_obs = rotate_observation(normalize_observation(obs, c, s), g, None)
        rhs_action = rotate_action(normalize_action(action, c, s), g, None)
        for key in ("eef_pos", "eef_quat", "gripper_qpos"):
            torch.testing.assert_close(lhs_obs[key], rhs_obs[key], rtol=0, atol=1e-14)
        torch.testing.assert_close(lhs_action, rhs_action, rtol=0, atol=1e-14)


def test_rotate_sample_is_a_world_rotation(generator):
    obs, action, rot = _sample(generator)
    center = (0.0, 0.0, 0.8)
    out_obs, out_action = rotate_sample(obs, action, 1.1, center)
    g = Rotation.from_euler("z", 1.1).as_matrix()
    np.testing.assert_allclose(out_obs["eef_pos"].numpy(), (obs["eef_pos"].numpy() - center) @ g.T + center, atol=1e-14)
    np.testing.assert_allclose(Rotation.from_quat(out_obs["eef_quat"].numpy()).as_matrix(), g @ rot.numpy(), atol=1e-12)
    np.testing.assert_allclose(out_action[:, 3:6].numpy(), action[:, 3:6].numpy() @ g.T, atol=1e-14)
    assert torch.equal(out_obs["gripper_qpos"], obs["gripper_qpos"]) and torch.equal(out_action[:, 9], action[:, 9])
    # a batch of angles equals sample-by-sample
    bobs, baction, _ = _sample(generator, batch=(3,))
    angles = torch.tensor([0.1, 2.0, 4.0], dtype=torch.float64)
    r_obs, r_action = rotate_sample(bobs, baction, angles, center)
    for b in range(3):
        one_obs, one_action = rotate_sample({k: v[b] for k, v in bobs.items()}, baction[b], float(angles[b]), center)
        torch.testing.assert_close(r_obs["eef_quat"][b], one_obs["eef_quat"], rtol=0, atol=1e-14)
        torch.testing.assert_close(r_action[b], one_action, rtol=0, atol=1e-14)


def test_draw_z_angles_respects_the_bound_and_falls_back():
    u = sample_uniforms(0, 0, np.arange(3), 64)
    offsets = np.array([[[0.1, 0.0, 0.05]], [[0.3, 0.3, 0.0]], [[0.0, 0.25, -0.3]]])
    angles = draw_z_angles(u, offsets, scale=0.3)
    assert not np.isnan(angles[0])
    assert np.isnan(angles[1])  # a corner point leaves the box under any rotation but quarter turns
    a = angles[2]
    assert max(abs(math.cos(a) * 0.0 - math.sin(a) * 0.25), abs(math.sin(a) * 0.0 + math.cos(a) * 0.25)) <= 0.3
    # the first candidate that fits is taken
    first = np.flatnonzero(np.abs(0.1 * np.cos(2 * np.pi * u[0])) <= 0.3)
    assert angles[0] == pytest.approx(2 * np.pi * u[0, first[0]])


def test_sample_uniforms_depend_only_on_seed_epoch_index():
    a = sample_uniforms(1, 2, np.array([5, 9, 11]), 4)
    b = sample_uniforms(1, 2, np.array([11, 5]), 4)
    np.testing.assert_array_equal(a[[2, 0]], b)
    assert not np.array_equal(a, sample_uniforms(1, 3, np.array([5, 9, 11]), 4))
    assert not np.array_equal(a, sample_uniforms(2, 2, np.array([5, 9, 11]), 4))
    u = sample_uniforms(0, 0, np.arange(20000), 2)
    assert 0 <= u.min() and u.max() < 1
    assert abs(u.mean() - 0.5) < 0.01 and abs(np.corrcoef(u[:, 0], u[:, 1])[0, 1]) < 0.03


def test_dataset_rotation_matches_the_group_action_and_stays_in_bounds(make_file):
    path = make_file(n_demos=3)
    config = DataConfig(path=path, rotation_augmentation=True, seed=4)
    train, _, normalizer = build_datasets(config)
    plain = SequenceDataset(
        train.store, train.episodes, config.replace(rotation_augmentation=False), normalizer, train=True
    )
    train.set_epoch(2)
    c = torch.tensor(normalizer.center, dtype=torch.float64)
    s = torch.tensor(normalizer.scale, dtype=torch.float64)
    indices = np.arange(len(train))
    u = sample_uniforms(4, 2, indices, config.rotation_max_tries)
    samples = train.__getitems__(list(indices))
    for i in indices[::3]:
        aug, ref = samples[i], plain[int(i)]
        offsets = np.concatenate([ref["obs"]["eef_pos"].numpy(), ref["action"][:, :3].numpy()]).astype(
            np.float64
        ) - np.array(normalizer.center)
        angle = draw_z_angles(u[i : i + 1], offsets[None], normalizer.scale)[0]
        assert not np.isnan(angle)
        g = rotation_about_z(float(angle))
        expected_obs = rotate_observation(
            normalize_observation({k: v.double() for k, v in ref["obs"].items() if k != "image"}, c, s), g
        )
        expected_action = rotate_action(normalize_action(ref["action"].double(), c, s), g)
        got_obs = normalize_observation({k: v.double() for k, v in aug["obs"].items() if k != "image"}, c, s)
        got_action = normalize_action(aug["action"].double(), c, s)
        torch.testing.assert_close(got_obs["eef_pos"], expected_obs["eef_pos"], rtol=0, atol=2e-6)
        torch.testing.assert_close(got_obs["eef_quat"], expected_obs["eef_quat"], rtol=0, atol=2e-6)
        torch.testing.assert_close(got_action, expected_action, rtol=0, atol=2e-6)
        assert torch.equal(aug["obs"]["image"], ref["obs"]["image"])  # the eye-in-hand view is untouched
        assert torch.equal(aug["obs"]["gripper_qpos"], ref["obs"]["gripper_qpos"])
    positions = torch.cat(
        [
            torch.stack([x["obs"]["eef_pos"] for x in samples]).reshape(-1, 3),
            torch.stack([x["action"][:, :3] for x in samples]).reshape(-1, 3),
        ]
    )
    assert ((positions.double() - c) / s).abs().max() <= 1 + 1e-6
    assert train.rotation_stats() == {"rotated": len(train), "unrotated_fallbacks": 0}


def test_unfittable_samples_are_kept_unrotated_and_counted(make_file):
    path = make_file(n_demos=2)
    config = DataConfig(path=path, rotation_augmentation=True, rotation_max_tries=8)
    train, _, normalizer = build_datasets(config)
    # a normaliser whose box is tighter than the data: no angle can fit, every sample falls back
    tight = PositionNormalizer(normalizer.center, normalizer.scale * 0.1)
    ds = SequenceDataset(train.store, train.episodes, config, tight, train=True)
    plain = SequenceDataset(train.store, train.episodes, config.replace(rotation_augmentation=False), tight, train=True)
    for i in range(0, len(ds), 5):
        assert torch.equal(ds[i]["action"], plain[i]["action"])
    assert ds.rotation_stats() == {"rotated": 0, "unrotated_fallbacks": len(range(0, len(ds), 5))}


def test_augmentation_is_a_function_of_seed_epoch_index(make_file):
    path = make_file(n_demos=2)
    train, val, _ = build_datasets(
        DataConfig(path=path, rotation_augmentation=True, color_jitter=True, val_fraction=0.5)
    )
    a = train[3]
    assert torch.equal(a["action"], train[3]["action"])
    assert torch.equal(a["action"], train.__getitems__([7, 3, 1])[1]["action"])  # batch composition does not matter
    assert torch.equal(a["obs"]["image"], train.__getitems__([3, 0])[0]["obs"]["image"])
    train.set_epoch(1)
    assert not torch.equal(a["action"], train[3]["action"])
    train.set_epoch(0)
    train.set_seed(9)
    assert not torch.equal(a["action"], train[3]["action"])
    # validation samples are never augmented
    ref = SequenceDataset(
        val.store,
        val.episodes,
        val.config.replace(rotation_augmentation=False, color_jitter=False),
        val.normalizer,
        train=True,
    )
    assert torch.equal(val[2]["action"], ref[2]["action"]) and torch.equal(
        val[2]["obs"]["image"], ref[2]["obs"]["image"]
    )


def test_color_jitter():
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (2, 2, 3, 8, 8), dtype=np.uint8)
    assert np.array_equal(color_jitter(images, np.ones((2, 3))), images)
    half = color_jitter(images, np.array([[0.5, 1.0, 1.0], [1.0, 1.0, 1.0]]))
    np.testing.assert_array_equal(half[0], np.clip(np.rint(images[0] * np.float32(0.5)), 0, 255).astype(np.uint8))
    np.testing.assert_array_equal(half[1], images[1])
    gray = np.repeat(rng.integers(0, 256, (1, 2, 1, 8, 8), dtype=np.uint8), 3, axis=2)
    desaturated = color_jitter(gray, np.array([[1.0, 1.0, 0.3]]))
    assert np.abs(desaturated.astype(int) - gray).max() <= 1  # saturation does not change a gray image
    flat = color_jitter(images[:1], np.array([[1.0, 0.0, 1.0]]))  # zero contrast: every pixel the frame's mean luma
    assert np.ptp(flat[0, 0]) <= 1
