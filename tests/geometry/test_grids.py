import math

import pytest
import torch

from isp.geometry.grids import healpix_hemisphere, healpix_sphere, quarter_turn_permutation
from isp.geometry.rotations import rotation_about_z


@pytest.mark.parametrize("nside", [1, 2, 4, 8])
def test_sphere_is_unit_vectors_with_equal_area_count(nside):
    points = healpix_sphere(nside)
    assert points.shape == (12 * nside**2, 3) and points.dtype == torch.float64
    assert torch.allclose(points.norm(dim=-1), torch.ones(len(points), dtype=torch.float64), atol=1e-14)
    # equal-area pixels: the centres balance out
    assert points.mean(0).abs().max() < 1e-12
    assert torch.unique(points, dim=0).shape[0] == len(points)


def test_paper_grid_sizes():
    assert healpix_sphere(2).shape == (48, 3)
    hemisphere = healpix_hemisphere(8)
    assert hemisphere.shape == (400, 3)
    assert (hemisphere[:, 2] >= 0).all()
    assert (hemisphere[:, 2] == 0).sum() == 32  # the equator ring
    assert torch.allclose(hemisphere[0, :2].norm(), torch.tensor(math.sin(math.acos(1 - 1 / 192)), dtype=torch.float64))


@pytest.mark.parametrize("nside", [2, 4, 8])
@pytest.mark.parametrize("grid", [healpix_sphere, healpix_hemisphere])
def test_quarter_turn_permutes_the_grid(nside, grid):
    points = grid(nside)
    perm = quarter_turn_permutation(points)
    turned = points @ rotation_about_z(math.pi / 2).T
    assert (turned - points[perm]).abs().max() < 1e-14
    assert torch.equal(torch.sort(perm).values, torch.arange(len(points)))
    # four quarter turns are the identity, and no point except a pole is fixed
    assert torch.equal(perm[perm[perm[perm]]], torch.arange(len(points)))
    fixed = perm == torch.arange(len(points))
    assert (points[fixed, :2].norm(dim=-1) < 1e-12).all()


def test_permutation_rotates_signals():
    points = healpix_hemisphere(4)
    perm = quarter_turn_permutation(points)
    rz = rotation_about_z(math.pi / 2)
    signal = points[:, 0] + 2 * points[:, 1] ** 2 + points[:, 2]  # f(p)
    rotated = signal[torch.argsort(perm)]  # (Rz f)(p) = f(Rz^-1 p)
    expected = points @ rz  # rows are Rz^-1 p
    assert torch.allclose(rotated, expected[:, 0] + 2 * expected[:, 1] ** 2 + expected[:, 2], atol=1e-14)


def test_rejects_sets_without_quarter_turn_symmetry():
    with pytest.raises(ValueError, match="not closed"):
        quarter_turn_permutation(torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.5, 0.0]], dtype=torch.float64))
    with pytest.raises(ValueError, match="power of 2"):
        healpix_sphere(3)
