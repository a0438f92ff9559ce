"""Upside-down (OpenGL-convention) robosuite images are flipped upright when decoded."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from isp.data import DataConfig
from isp.data.checks import inspect
from isp.data.convention import image_convention
from isp.data.store import load_store
from isp.data.synthetic import controller_env_args, write_robomimic_file
from isp.errors import ConfigError, DatasetError

IMAGE = "robot0_eye_in_hand_image"


def stored_images(path) -> np.ndarray:
    with h5py.File(path, "r") as f:
        return f[f"data/demo_0/obs/{IMAGE}"][()]


def decoded_images(path, tmp_path=None, **config) -> tuple[np.ndarray, tuple[str, str]]:
    store = load_store(DataConfig(path=str(path), n_demos=1, cache_dir=tmp_path, **config))
    return np.asarray(store.arrays["image"]).transpose(0, 2, 3, 1), store.image_convention


@pytest.mark.parametrize("cache", [False, True])
def test_foreign_robosuite_images_are_flipped_upright(tmp_path, cache):
    path = write_robomimic_file(
        tmp_path / "mimicgen_like.hdf5", n_demos=1, length=6, image_size=(10, 12), image_convention=None
    )
    raw = stored_images(path)
    images, (convention, why) = decoded_images(path, tmp_path / "cache" if cache else None)
    assert convention == "opengl" and "robosuite" in why
    np.testing.assert_array_equal(images, raw[:, ::-1])
    assert not np.array_equal(images, raw)
    # the user can say the file is upright after all; the cache is keyed by the setting
    images, (convention, _) = decoded_images(path, tmp_path / "cache" if cache else None, image_convention="opencv")
    assert convention == "opencv"
    np.testing.assert_array_equal(images, raw)


def test_stated_and_absent_conventions(tmp_path):
    ours = write_robomimic_file(tmp_path / "ours.hdf5", n_demos=1, length=6, image_convention="opencv (upright)")
    images, (convention, _) = decoded_images(ours)
    assert convention == "opencv"
    np.testing.assert_array_equal(images, stored_images(ours))
    images, (convention, why) = decoded_images(ours, image_convention="opengl")
    assert convention == "opengl" and why == "set by data.image_convention"
    np.testing.assert_array_equal(images, stored_images(ours)[:, ::-1])
    real = write_robomimic_file(tmp_path / "real.hdf5", n_demos=1, length=6, env_args={}, actions="10d")
    assert decoded_images(real)[1][0] == "opencv"
    assert inspect(ours)["image_convention"][0] == "opencv"


def test_generated_simulator_files_are_not_flipped(tmp_path):
    from isp.sim.env import env_args_for

    assert image_convention("auto", env_args_for("lift"))[0] == "opencv"
    converted = dict(controller_env_args(), isp={"converted_from_delta": True})  # `isp convert-delta` output
    assert image_convention("auto", converted)[0] == "opengl"


def test_bad_conventions_are_one_line_errors():
    with pytest.raises(ConfigError, match="image_convention must be one of"):
        DataConfig(path="x.hdf5", image_convention="upside-down")
    with pytest.raises(DatasetError, match=r"f.hdf5: data/env_args: isp.image_convention 'sideways'"):
        image_convention("auto", {"type": 1, "isp": {"image_convention": "sideways"}}, "f.hdf5")


def test_camera_pipeline_is_applied_when_decoding(tmp_path):
    from isp.data.camera import CameraPipeline

    path = write_robomimic_file(tmp_path / "real.hdf5", n_demos=1, length=70, image_size=(20, 24))
    raw = stored_images(path)
    images, _ = decoded_images(path, tmp_path / "cache", camera_crop=16, camera_resize=8)
    assert images.shape == (70, 8, 8, 3)
    np.testing.assert_array_equal(images, CameraPipeline(crop=16, resize=8)(raw))
    with pytest.raises(
        DatasetError, match=r"real.hdf5: obs/robot0_eye_in_hand_image: .*smaller than the camera crop 32x32"
    ):
        decoded_images(path, camera_crop=32)
    with pytest.raises(ConfigError, match="camera pipeline"):
        DataConfig(path="x.hdf5", camera_resize=0)
