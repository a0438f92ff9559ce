import numpy as np
import pytest

from isp.data.camera import CameraPipeline
from isp.errors import ConfigError
from isp.policies.base import read_checkpoint


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def test_identity_for_simulator_frames(rng):
    frame = rng.integers(0, 256, (84, 84, 3), dtype=np.uint8)
    camera = CameraPipeline()
    assert camera.is_identity and camera(frame) is frame


def test_gopro_crop_and_resize_shape(rng):
    frames = rng.integers(0, 256, (2, 720, 720, 3), dtype=np.uint8)
    out = CameraPipeline(crop=480, resize=224)(frames)
    assert out.shape == (2, 224, 224, 3) and out.dtype == np.uint8
    # batched == frame by frame, and deterministic
    np.testing.assert_array_equal(out[1], CameraPipeline(crop=480, resize=224)(frames[1]))


def test_centre_crop_offsets(rng):
    frame = rng.integers(0, 256, (731, 720, 3), dtype=np.uint8)
    out = CameraPipeline(crop=480)(frame)
    np.testing.assert_array_equal(out, frame[125:605, 120:600])


def test_area_resize_is_block_mean(rng):
    frame = rng.integers(0, 256, (720, 720, 3), dtype=np.uint8)
    out = CameraPipeline(crop=480, resize=240, interpolation="area")(frame)
    crop = frame[120:600, 120:600].astype(np.float64)
    expected = crop.reshape(240, 2, 240, 2, 3).mean((1, 3))
    assert np.abs(out - expected).max() <= 0.5 + 1e-6  # rounding to uint8 only


@pytest.mark.parametrize("interpolation", ["area", "bilinear"])
def test_constant_image_stays_constant(interpolation):
    frame = np.full((720, 720, 3), 77, np.uint8)
    out = CameraPipeline(crop=480, resize=224, interpolation=interpolation)(frame)
    assert (out == 77).all()


def test_bilinear_antialiases_a_checkerboard():
    board = ((np.indices((480, 480)).sum(0) % 2) * 255).astype(np.uint8)[..., None].repeat(3, -1)
    out = CameraPipeline(resize=224, interpolation="bilinear")(board)
    assert np.abs(out.astype(int) - 127.5).max() < 20  # no aliasing into stripes


def test_round_trip_through_checkpoint_metadata(policy, tmp_path):
    camera = CameraPipeline(crop=480, resize=224, interpolation="bilinear")
    assert CameraPipeline.from_dict(camera.to_dict()) == camera
    policy.save_pretrained(tmp_path / "ckpt", metadata={"camera": camera.to_dict()})
    assert CameraPipeline.from_metadata(read_checkpoint(tmp_path / "ckpt")["metadata"]) == camera
    assert CameraPipeline.from_metadata({}) == CameraPipeline()


def test_bad_config_and_input():
    with pytest.raises(ConfigError, match="unknown key"):
        CameraPipeline.from_dict({"crop": 480, "size": 224})
    with pytest.raises(ConfigError, match="positive integer"):
        CameraPipeline(crop=0)
    with pytest.raises(ConfigError, match="interpolation"):
        CameraPipeline(interpolation="nearest")
    with pytest.raises(ValueError, match="smaller than the camera crop 480x480"):
        CameraPipeline(crop=480)(np.zeros((400, 640, 3), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        CameraPipeline(crop=4)(np.zeros((8, 8, 3), np.float32))
    with pytest.raises(ValueError, match="RGB"):
        CameraPipeline(crop=4)(np.zeros((8, 8), np.uint8))
