"""Real spherical harmonics and Wigner-D: equivariance, homomorphism, agreement with e3nn, round trips."""

import math

import pytest
import torch
from e3nn import o3
from scipy.spatial.transform import Rotation

from isp.geometry.harmonics import (
    flat_wigner,
    matrix_to_euler_yxy,
    sh_dim,
    so3_block_slices,
    so3_dim,
    spherical_harmonics,
    wigner_D,
    wigner_D_blocks,
    wigner_D_list,
)
from isp.geometry.rotations import random_rotations, rotation_about_z

LMAX = 6


@pytest.fixture
def rotations():
    g = torch.Generator().manual_seed(0)
    special = torch.tensor(Rotation.create_group("I").as_matrix())  # includes b = 0 / pi (gimbal lock)
    return torch.cat([random_rotations(20, g), special, rotation_about_z(torch.arange(8) * math.pi / 4)])


def test_dims():
    assert sh_dim(6) == 49 and so3_dim(6) == 455 and so3_dim(7) == 680 and so3_dim(8) == 969
    assert so3_block_slices(6)[-1].stop == 455


def test_l1_is_the_rotation_and_l0_is_one(rotations):
    assert torch.allclose(wigner_D(rotations, 1), rotations, atol=1e-13)
    assert torch.equal(wigner_D(rotations, 0), torch.ones(len(rotations), 1, 1, dtype=torch.float64))


def test_euler_angles_reproduce_the_matrix(rotations):
    a, b, c = matrix_to_euler_yxy(rotations)
    assert torch.allclose(o3.angles_to_matrix(a, b, c), rotations, atol=1e-13)


def test_matches_e3nn_wigner_D(rotations):
    R = rotations[:20]
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        angles = o3.matrix_to_angles(R)
        for l in range(LMAX + 1):
            assert torch.allclose(wigner_D(R, l), o3.wigner_D(l, *angles), atol=1e-12), l
    finally:
        torch.set_default_dtype(previous)


def test_homomorphism_and_orthogonality(rotations):
    g = torch.Generator().manual_seed(1)
    R1, R2 = rotations, rotations[torch.randperm(len(rotations), generator=g)]
    for l, (D1, D2, D12) in enumerate(
        zip(wigner_D_list(R1, LMAX), wigner_D_list(R2, LMAX), wigner_D_list(R1 @ R2, LMAX))
    ):
        assert (D12 - D1 @ D2).abs().max() < 1e-12, l
        eye = torch.eye(2 * l + 1, dtype=torch.float64)
        assert (D1 @ D1.transpose(-1, -2) - eye).abs().max() < 1e-12, l
    # inverse
    D = wigner_D_blocks(R1, LMAX)
    assert torch.allclose(wigner_D_blocks(R1.transpose(-1, -2), LMAX), D.transpose(-1, -2), atol=1e-12)


def test_spherical_harmonics_equivariance(rotations):
    g = torch.Generator().manual_seed(2)
    points = torch.randn(30, 3, generator=g, dtype=torch.float64)
    Y = spherical_harmonics(points, LMAX)
    assert Y.shape == (30, 49)
    for R in rotations:
        lhs = spherical_harmonics(points @ R.T, LMAX)
        rhs = Y @ wigner_D_blocks(R, LMAX).T
        assert (lhs - rhs).abs().max() < 1e-12


def test_component_normalisation():
    points = torch.randn(10, 3, dtype=torch.float64)
    Y = spherical_harmonics(points, LMAX)
    for l in range(LMAX + 1):
        block = Y[:, l * l : (l + 1) ** 2]
        assert torch.allclose((block**2).sum(-1), torch.full((10,), 2.0 * l + 1, dtype=torch.float64))


def test_sphere_round_trip():
    g = torch.Generator().manual_seed(3)
    points = torch.randn(400, 3, generator=g, dtype=torch.float64)
    Y = spherical_harmonics(points, LMAX)
    coeffs = torch.randn(5, 49, generator=g, dtype=torch.float64)
    back = torch.linalg.lstsq(Y, (coeffs @ Y.T).T).solution.T
    assert (back - coeffs).abs().max() < 1e-10


def test_flat_wigner_orthonormal_under_haar_measure():
    # Monte Carlo over Haar samples: (1/N) W^T W -> identity (sqrt(2l+1) D^l_ij are orthonormal).
    g = torch.Generator().manual_seed(4)
    W = flat_wigner(random_rotations(40000, g), 2)
    gram = W.T @ W / len(W)
    assert (gram - torch.eye(so3_dim(2), dtype=torch.float64)).abs().max() < 0.06


def test_flat_wigner_evaluates_signals_and_round_trips():
    g = torch.Generator().manual_seed(5)
    R = random_rotations(1000, g)
    W = flat_wigner(R, LMAX)
    assert W.shape == (1000, 455)
    F = torch.randn(455, generator=g, dtype=torch.float64)
    values = W @ F
    explicit = sum(
        math.sqrt(2 * l + 1) * (F[s].reshape(2 * l + 1, 2 * l + 1) * D).sum((-1, -2))
        for l, (s, D) in enumerate(zip(so3_block_slices(LMAX), wigner_D_list(R, LMAX)))
    )
    assert torch.allclose(values, explicit, atol=1e-11)
    assert (torch.linalg.lstsq(W, values[:, None]).solution[:, 0] - F).abs().max() < 1e-9
    # left translation: f(h^-1 g) has coefficients D(h)^T acting on each block's rows
    h = R[0]
    shifted = flat_wigner(h.T @ R, LMAX) @ F
    F_h = torch.cat(
        [(D @ F[s].reshape(D.shape)).flatten() for s, D in zip(so3_block_slices(LMAX), wigner_D_list(h, LMAX))]
    )
    assert torch.allclose(shifted, W @ F_h, atol=1e-11)


def test_float32_is_accurate_too(rotations):
    R = rotations.float()
    D = wigner_D_list(R, LMAX)
    D12 = wigner_D_list(R @ R, LMAX)
    for l in range(LMAX + 1):
        assert (D12[l] - D[l] @ D[l]).abs().max() < 5e-5


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, 3\)"):
        wigner_D(torch.zeros(4, 3), 2)
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        spherical_harmonics(torch.zeros(4, 2), 2)
