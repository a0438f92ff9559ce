"""The synthetic robomimic writer other tests rely on: valid, smooth, both action formats consistent."""

import json

import h5py
import numpy as np
from scipy.spatial.transform import Rotation

from isp.data import check, write_robomimic_file


def test_synthetic_file_is_valid_and_consistent(tmp_path):
    path = write_robomimic_file(tmp_path / "s.hdf5", n_demos=3, length=40, image_size=(10, 14), seed=2)
    assert check(path) == []
    with h5py.File(path) as f:
        assert (
            json.loads(f["data"].attrs["env_args"])["env_kwargs"]["controller_configs"]["body_parts"]["right"][
                "input_type"
            ]
            == "absolute"
        )
        assert f["data"].attrs["total"] == 120
        assert [n.decode() for n in f["mask/train"][()]] == ["demo_0", "demo_1"]
        d = f["data/demo_0"]
        assert d["obs/robot0_eye_in_hand_image"].shape == (40, 10, 14, 3)
        pos, quat = d["obs/robot0_eef_pos"][()], d["obs/robot0_eef_quat"][()]
        a7, a10 = d["actions"][()], d["actions_10d"][()]
    # the action of step t is the pose of step t + 1 (the last step holds its pose)
    np.testing.assert_allclose(a10[:-1, :3], pos[1:], atol=1e-12)
    matrix = Rotation.from_quat(quat).as_matrix()
    np.testing.assert_allclose(a10[:-1, 3:6], matrix[1:, :, 0], atol=1e-12)
    np.testing.assert_allclose(a10[:-1, 6:9], matrix[1:, :, 1], atol=1e-12)
    np.testing.assert_allclose(
        Rotation.from_rotvec(a7[:, 3:6]).as_matrix(),
        Rotation.from_quat(quat[np.minimum(np.arange(40) + 1, 39)]).as_matrix(),
        atol=1e-12,
    )
    assert np.abs(np.diff(pos, axis=0)).max() < 0.02  # smooth
    assert set(np.unique(a7[:, 6])) == {-1.0, 1.0}
