import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from isp.geometry import rotations as rot


@pytest.fixture
def scipy_rotations():
    return Rotation.random(500, random_state=1)


def test_quat_matrix_against_scipy(scipy_rotations):
    quat = scipy_rotations.as_quat()  # xyzw
    np.testing.assert_allclose(rot.quat_to_matrix(quat), scipy_rotations.as_matrix(), atol=1e-12)
    back = rot.matrix_to_quat(scipy_rotations.as_matrix())
    expected = np.where(quat[:, 3:] < 0, -quat, quat)
    np.testing.assert_allclose(back, expected, atol=1e-12)


def test_rotvec_against_scipy(scipy_rotations):
    rotvec = scipy_rotations.as_rotvec()
    np.testing.assert_allclose(rot.rotvec_to_matrix(rotvec), scipy_rotations.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(rot.matrix_to_rotvec(scipy_rotations.as_matrix()), rotvec, atol=1e-10)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-5, np.pi - 1e-7, np.pi])
def test_rotvec_edge_angles(angle):
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    rotvec = axis * angle
    matrix = Rotation.from_rotvec(rotvec).as_matrix()
    np.testing.assert_allclose(rot.rotvec_to_matrix(rotvec), matrix, atol=1e-12)
    back = rot.matrix_to_rotvec(matrix)
    # near pi the axis sign is ambiguous: compare the rotations, not the vectors
    np.testing.assert_allclose(Rotation.from_rotvec(back).as_matrix(), matrix, atol=1e-7)
    assert np.linalg.norm(back) <= np.pi + 1e-12


def test_rot6d_round_trip_and_gram_schmidt(scipy_rotations):
    matrix = scipy_rotations.as_matrix()
    six = rot.matrix_to_rot6d(matrix)
    np.testing.assert_allclose(six[:, :3], matrix[:, :, 0])
    np.testing.assert_allclose(six[:, 3:], matrix[:, :, 1])
    np.testing.assert_allclose(rot.rot6d_to_matrix(six), matrix, atol=1e-12)
    noisy = six + 0.05 * np.random.default_rng(0).standard_normal(six.shape)
    out = rot.rot6d_to_matrix(noisy)
    np.testing.assert_allclose(out @ np.swapaxes(out, -1, -2), np.broadcast_to(np.eye(3), out.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(out), 1.0, atol=1e-12)


def test_orthonormalize_recovers_rotation(scipy_rotations):
    matrix = scipy_rotations.as_matrix()
    noisy = matrix + 1e-4 * np.random.default_rng(0).standard_normal(matrix.shape)
    out = rot.orthonormalize(noisy)
    np.testing.assert_allclose(np.linalg.det(out), 1.0, atol=1e-12)
    assert np.abs(out - matrix).max() < 1e-3


def test_torch_and_numpy_agree():
    q = torch.randn(7, 4, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    assert torch.allclose(rot.quat_to_matrix(q), torch.from_numpy(rot.quat_to_matrix(q.numpy())))


def test_rotation_about_z_and_random_rotations():
    g = rot.rotation_about_z(torch.tensor([np.pi / 2], dtype=torch.float64))
    np.testing.assert_allclose(g[0] @ torch.tensor([1.0, 0, 0], dtype=torch.float64), [0, 1, 0], atol=1e-15)
    r = rot.random_rotations(100, torch.Generator().manual_seed(0))
    assert torch.allclose(torch.linalg.det(r), torch.ones(100, dtype=torch.float64))


def test_shape_errors_name_the_function():
    with pytest.raises(ValueError, match="quat_to_matrix"):
        rot.quat_to_matrix(torch.zeros(3, 3))
