"""Finite groups, orbit sets and SO(3) orbit grids."""

import math

import pytest
import torch

from isp.geometry.groups import (
    cyclic_group_z,
    gram_is_full_rank,
    icosahedral_group,
    left_action_permutation,
    orbit_set,
    rotation_angle,
    so3_orbit_grid,
    spread_offsets,
    symmetry_group,
)
from isp.geometry.harmonics import flat_wigner
from isp.geometry.rotations import random_rotations


def _closure_indices(G: torch.Tensor) -> torch.Tensor:
    """(|G|, |G|) index of G[a] @ G[b] in G (asserts closure)."""
    return left_action_permutation(G, G)


def test_icosahedral_group_closure_and_classes():
    H = icosahedral_group()
    assert H.shape == (60, 3, 3)
    assert torch.allclose(H[0], torch.eye(3, dtype=torch.float64))
    assert torch.allclose(H @ H.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(60, 3, 3), atol=1e-12)
    assert torch.allclose(torch.linalg.det(H), torch.ones(60, dtype=torch.float64))
    table = _closure_indices(H)  # raises if not closed
    assert all(sorted(row.tolist()) == list(range(60)) for row in table.T)  # Latin square
    degrees = torch.round(torch.rad2deg(rotation_angle(H))).to(torch.int64)
    counts = {int(d): int((degrees == d).sum()) for d in torch.unique(degrees)}
    assert counts == {0: 1, 72: 12, 120: 20, 144: 12, 180: 15}


def test_cyclic_group_about_z():
    C = cyclic_group_z(8)
    assert C.shape == (8, 3, 3)
    _closure_indices(C)
    z = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    assert torch.allclose(C @ z, z.expand(8, 3))
    assert torch.allclose(rotation_angle(C[1]), torch.tensor(math.pi / 4, dtype=torch.float64))
    assert torch.equal(symmetry_group("C8"), C) and torch.equal(symmetry_group("I60"), icosahedral_group())
    with pytest.raises(ValueError, match="unknown symmetry group"):
        symmetry_group("D4")


def test_orbit_set_is_closed_and_ordered():
    H = icosahedral_group()
    offsets = spread_offsets(H, 3, seed=1)
    S = orbit_set(H, offsets)
    assert S.shape == (180, 3, 3)
    assert torch.allclose(S[:60], H)  # identity offset first
    assert torch.allclose(S[60 + 7], H[7] @ offsets[1])
    perm = left_action_permutation(H, S)
    assert perm.shape == (60, 180)
    for a in (1, 17, 59):
        assert torch.allclose(H[a] @ S, S[perm[a]], atol=1e-12)


def test_non_closed_set_is_rejected():
    H = icosahedral_group()
    S = torch.cat([H, random_rotations(1, torch.Generator().manual_seed(0))])
    with pytest.raises(ValueError, match="not closed"):
        left_action_permutation(H, S)


def test_spread_offsets_keep_orbits_apart():
    H = icosahedral_group()
    S = orbit_set(H, spread_offsets(H, 10, seed=0))
    cos = ((S.flatten(-2) @ S.flatten(-2).T) - 1) / 2
    cos.fill_diagonal_(-1)
    min_angle = torch.rad2deg(torch.acos(cos.clamp(-1, 1).max()))
    assert min_angle > 15.0  # 10 random orbits would typically come far closer


@pytest.mark.parametrize("name,n_points", [("I60", 1440), ("C8", 1440)])
def test_activation_grid_full_rank_and_closed(name, n_points):
    H = symmetry_group(name)
    grid = so3_orbit_grid(H, n_points, lmax=6)
    assert len(grid) == n_points
    W = flat_wigner(grid, 6)
    s = torch.linalg.svdvals(W)
    assert int((s > 1e-8 * s[0]).sum()) == 455 and gram_is_full_rank(W)
    assert s[0] / s[-1] < 3.0  # well conditioned, not just full rank
    left_action_permutation(H, grid)


def test_too_few_orbits_are_rejected():
    # 8 orbits of I60 (480 points) cannot carry all 455 coefficients: the H-invariant functions
    # alone need 14 orbits (degree 0 and the invariant of degree 6, 1 + 13 columns).
    with pytest.raises(ValueError, match="rank"):
        so3_orbit_grid(icosahedral_group(), 480, lmax=6)


def test_gram_rank_check():
    W = torch.randn(50, 10, dtype=torch.float64)
    assert gram_is_full_rank(W)
    W[:, 3] = W[:, 1] - 2 * W[:, 7]
    assert not gram_is_full_rank(W)


@pytest.mark.parametrize("name,n,fingerprint", [("I60", 48, 231.6954143379407), ("C8", 360, 8704.622421594337)])
def test_spread_offsets_are_pinned(name, n, fingerprint):
    # the activation grid is rebuilt (not stored) when a checkpoint loads: it must never drift
    offsets = spread_offsets(symmetry_group(name), n)
    weights = torch.arange(9 * n, dtype=torch.float64).reshape(n, 3, 3)
    assert abs((offsets * weights).sum().item() - fingerprint) < 1e-8
