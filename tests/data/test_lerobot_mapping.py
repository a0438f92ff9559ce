"""Orientation formats of the LeRobot feature mapping: each converts to the same rotation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from isp.data.lerobot.mapping import Column, rotation_problem, rotation_to_matrix, rotation_width
from isp.errors import ConfigError
from isp.geometry.rotations import matrix_to_quat, matrix_to_rot6d, matrix_to_rotvec, random_rotations


def _axis(axis: int, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros((len(angle), 3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[:, axis, axis], out[:, i, i], out[:, j, j], out[:, i, j], out[:, j, i] = 1, c, c, -s, s
    return out


@pytest.fixture
def rotations() -> np.ndarray:
    return random_rotations(16, torch.Generator().manual_seed(0)).numpy()


def test_formats_agree(rotations: np.ndarray):
    quat = matrix_to_quat(rotations)
    angles = np.random.default_rng(0).uniform(-1.2, 1.2, (16, 3))
    cases = {
        "quat_xyzw": (quat, rotations),
        "quat_wxyz": (quat[:, [3, 0, 1, 2]], rotations),
        "rotvec": (matrix_to_rotvec(rotations), rotations),
        "rot6d": (matrix_to_rot6d(rotations), rotations),
        "rot6d_rows": (matrix_to_rot6d(np.swapaxes(rotations, 1, 2)), rotations),
        "matrix": (rotations.reshape(16, 9), rotations),
        # extrinsic x, then y, then z about the fixed axes: R = Rz Ry Rx
        "euler_xyz": (angles, _axis(2, angles[:, 2]) @ _axis(1, angles[:, 1]) @ _axis(0, angles[:, 0])),
        # intrinsic Z, then Y', then X'': R = Rz Ry Rx with the angles in that order
        "euler_ZYX": (angles, _axis(2, angles[:, 0]) @ _axis(1, angles[:, 1]) @ _axis(0, angles[:, 2])),
    }
    for fmt, (values, expected) in cases.items():
        assert values.shape[1] == rotation_width(fmt)
        np.testing.assert_allclose(rotation_to_matrix(values, fmt), expected, atol=1e-9, err_msg=fmt)
        assert rotation_problem(values, fmt, 1e-3) is None


def test_invalid_orientations_are_reported(rotations: np.ndarray):
    quat = matrix_to_quat(rotations)
    quat[3] *= 1.1
    step, what = rotation_problem(quat, "quat_xyzw", 1e-3)
    assert step == 3 and "non-unit quaternion" in what
    rot6d = matrix_to_rot6d(rotations)
    rot6d[5, 3:] = rot6d[5, :3]
    assert rotation_problem(rot6d, "rot6d", 1e-3)[0] == 5


@pytest.mark.parametrize("fmt", ["quat", "euler_xxy", "euler_xYz", "axis_angle", ""])
def test_unknown_formats(fmt: str):
    with pytest.raises(ConfigError, match="orientation format"):
        rotation_width(fmt)


def test_column_specs():
    column = Column.parse("observation.state[3:7]", "eef_rot")
    assert (column.feature, column.start, column.stop, column.width((8,))) == ("observation.state", 3, 7, 4)
    assert str(column) == "observation.state[3:7]" and str(Column.parse("action", "action")) == "action"
    assert Column.parse("observation.state[7:]", "gripper").width((8,)) == 1
    with pytest.raises(ConfigError, match="FEATURE\\[START:STOP\\]"):
        Column.parse("observation.state[3]", "eef_rot")
