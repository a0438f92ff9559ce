"""Sampling SO(3) signals on S, the equivariant irreps embedding, and the frame decoder."""

import pytest
import torch

from isp.geometry.groups import (
    cyclic_group_z,
    icosahedral_group,
    left_action_permutation,
    orbit_set,
    so3_orbit_grid,
    spread_offsets,
)
from isp.geometry.harmonics import flat_wigner, rotate_so3_coefficients
from isp.geometry.rotations import random_rotations
from isp.nn.group_sampling import (
    FrameDecoder,
    GroupSampler,
    IrrepsEmbedding,
    IrrepsToSO3,
    frames_to_vectors,
    vectors_to_frames,
)

LMAX = 6


def rel(a, b):
    return ((a - b).norm() / b.norm()).item()


@pytest.fixture(scope="module")
def H():
    return icosahedral_group()


def test_sampler_values_and_permutation(H):
    S = orbit_set(H, spread_offsets(H, 2, seed=3))
    perm = left_action_permutation(H, S)
    sampler = GroupSampler(S, LMAX).double()
    F = torch.randn(2, 3, 455, dtype=torch.float64)
    values = sampler(F)
    assert values.shape == (2, 120, 3)
    assert torch.allclose(values[0, 5, 1], flat_wigner(S[5], LMAX) @ F[0, 1])
    for a in (0, 11, 42):
        # f'(s) = f(h^-1 s): the sample at h s of the rotated signal is the sample at s of f
        moved = sampler(rotate_so3_coefficients(F, H[a], LMAX))
        assert torch.allclose(moved[:, perm[a]], values, atol=1e-12)


def test_embedding_is_equivariant_and_general():
    torch.manual_seed(0)
    embed = IrrepsEmbedding(2, 3, 8).double()
    s = torch.randn(4, 2, dtype=torch.float64)
    v = torch.randn(4, 3, 3, dtype=torch.float64)
    F = embed(s, v)
    assert F.shape == (4, 8, 10)
    for R in random_rotations(3, torch.Generator().manual_seed(1)):
        assert rel(embed(s, v @ R.T), rotate_so3_coefficients(F, R, 1)) < 1e-13


def test_irreps_to_so3_is_H_equivariant(H):
    torch.manual_seed(1)
    grid = so3_orbit_grid(H, 1440, LMAX)
    lift = IrrepsToSO3(1, 3, 6, LMAX, grid).double()
    s = torch.randn(5, 1, dtype=torch.float64)
    v = torch.randn(5, 3, 3, dtype=torch.float64)
    F = lift(s, v)
    assert F.shape == (5, 6, 455)
    worst = max(rel(lift(s, v @ h.T), rotate_so3_coefficients(F, h, LMAX)) for h in H)
    assert worst < 1e-12


@pytest.mark.parametrize("group", ["I60", "C8"])
def test_frame_decoder_is_equivariant(group):
    G = icosahedral_group() if group == "I60" else cyclic_group_z(8)
    S = orbit_set(G, spread_offsets(G, 2, seed=0))
    perm = left_action_permutation(G, S)
    decoder = FrameDecoder(S, 1, 3).double()
    u = torch.randn(2, 16, len(S), 10, dtype=torch.float64)
    scalars, vectors = decoder(u)
    assert scalars.shape == (2, 16, 1) and vectors.shape == (2, 16, 3, 3)
    for a in range(0, len(G), 7):
        # u'(s) = u(h^-1 s)  <=>  u'[perm[a]] = u
        moved = torch.empty_like(u)
        moved[:, :, perm[a]] = u
        s2, v2 = decoder(moved)
        assert torch.allclose(s2, scalars, atol=1e-13)
        assert torch.allclose(v2, vectors @ G[a].T, atol=1e-13)


def test_frames_round_trip():
    S = icosahedral_group()
    v = torch.randn(4, 3, dtype=torch.float64)
    local = vectors_to_frames(v, S)
    assert local.shape == (4, 60, 3)
    assert torch.allclose(local[:, 9], v @ S[9])  # s^T v
    assert torch.allclose(frames_to_vectors(local, S), v)
    decoder = FrameDecoder(S, 0, 1).double()
    assert torch.allclose(decoder(local)[1][:, 0], v)


def test_bad_shapes():
    with pytest.raises(ValueError, match="IrrepsEmbedding"):
        IrrepsEmbedding(2, 3, 4)(torch.randn(1, 2), torch.randn(1, 2, 3))
    with pytest.raises(ValueError, match="GroupSampler"):
        GroupSampler(icosahedral_group(), LMAX)(torch.randn(2, 3, 10))
