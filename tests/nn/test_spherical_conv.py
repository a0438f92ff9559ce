"""S2 and SO(3) convolutions (exactly SO(3)-equivariant) and the SO(3) activation (exactly H-equivariant)."""

import pytest
import torch

from isp.geometry.grids import healpix_sphere
from isp.geometry.groups import cyclic_group_z, icosahedral_group, so3_orbit_grid
from isp.geometry.harmonics import flat_wigner, rotate_so3_coefficients, rotate_sphere_coefficients, spherical_harmonics
from isp.geometry.rotations import random_rotations
from isp.nn.spherical_conv import S2Conv, SO3Activation, SO3Conv, so3_local_grid

LMAX = 6


def rel(a, b):
    return ((a - b).norm() / b.norm()).item()


@pytest.fixture(scope="module")
def rotations():
    return random_rotations(4, torch.Generator().manual_seed(0))


@pytest.fixture(scope="module")
def grid_I60():
    return so3_orbit_grid(icosahedral_group(), 1440, LMAX)


def test_local_grid():
    g = so3_local_grid()
    assert g.shape == (168, 3, 3)
    y = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    tilt = torch.rad2deg(torch.acos((g @ y)[:, 1].clamp(-1, 1)))
    assert tilt.max() < 22.5 + 1e-9 and tilt.min() > 7.5 - 1e-9


def test_s2conv_is_so3_equivariant(rotations):
    torch.manual_seed(0)
    conv = S2Conv(5, 4, LMAX).double()
    x = torch.randn(3, 5, 49, dtype=torch.float64)
    y = conv(x)
    assert y.shape == (3, 4, 455)
    for R in rotations:
        assert rel(conv(rotate_sphere_coefficients(x, R, LMAX)), rotate_so3_coefficients(y, R, LMAX)) < 1e-12


def test_s2conv_is_the_spatial_correlation():
    # f_out(g) = mean over the sphere of k(g^-1 x) f(x), checked by quadrature on a dense point set
    torch.manual_seed(1)
    conv = S2Conv(1, 1, 2).double()
    x = torch.randn(1, 1, 9, dtype=torch.float64)
    g = random_rotations(3, torch.Generator().manual_seed(2))
    pts = healpix_sphere(32)
    Y = spherical_harmonics(pts, 2)
    f = Y @ x[0, 0]
    w = conv.kernel()[0, 0]  # SH coefficients of the kernel
    k_rot = spherical_harmonics(torch.einsum("gji,pj->gpi", g, pts), 2) @ w  # k(g^-1 x)
    spatial = (k_rot * f).mean(-1)
    fourier = flat_wigner(g, 2) @ conv(x)[0, 0]
    assert torch.allclose(spatial, fourier, atol=1e-3 * fourier.abs().max().item())


def test_so3conv_is_so3_equivariant(rotations):
    torch.manual_seed(2)
    conv = SO3Conv(4, 3, LMAX).double()
    x = torch.randn(2, 4, 455, dtype=torch.float64)
    y = conv(x)
    assert y.shape == (2, 3, 455)
    for R in rotations:
        assert rel(conv(rotate_so3_coefficients(x, R, LMAX)), rotate_so3_coefficients(y, R, LMAX)) < 1e-12


def test_so3conv_power_is_preserved_at_init():
    torch.manual_seed(3)
    conv = SO3Conv(64, 64, LMAX).double()
    x = torch.randn(8, 64, 455, dtype=torch.float64)
    ratio = conv(x).pow(2).sum(-1).mean() / x.pow(2).sum(-1).mean()
    assert 0.5 < ratio < 2.0


@pytest.mark.parametrize("group", ["I60", "C8"])
def test_activation_is_exactly_H_equivariant(group, grid_I60, rotations):
    H = icosahedral_group() if group == "I60" else cyclic_group_z(8)
    grid = grid_I60 if group == "I60" else so3_orbit_grid(H, 1440, LMAX)
    torch.manual_seed(4)
    act = SO3Activation(LMAX, LMAX, grid).double()
    x = torch.randn(2, 3, 455, dtype=torch.float64)
    y = act(x)
    worst = max(rel(act(rotate_so3_coefficients(x, h, LMAX)), rotate_so3_coefficients(y, h, LMAX)) for h in H)
    assert worst < 1e-12
    outside = max(rel(act(rotate_so3_coefficients(x, R, LMAX)), rotate_so3_coefficients(y, R, LMAX)) for R in rotations)
    print(f"SO3Activation ({group}, {len(grid)} points): in-group {worst:.1e}, random rotations {outside:.1e}")
    assert outside > 1e-2  # the pointwise nonlinearity on an H-orbit grid is not SO(3)-equivariant (measured 0.14)


def test_activation_round_trip_and_lift(grid_I60):
    torch.manual_seed(5)
    identity = SO3Activation(LMAX, LMAX, grid_I60, activation="relu").double()
    x = torch.randn(4, 455, dtype=torch.float64)
    # a band-limited signal shifted to be positive on the grid passes ReLU unchanged
    x[:, 0] = 0.0
    x[:, 0] = (x @ identity.to_grid).abs().amax(-1) + 1.0
    assert torch.allclose(identity(x), x, atol=1e-10)
    lift = SO3Activation(1, LMAX, grid_I60).double()
    assert lift(torch.randn(2, 7, 10, dtype=torch.float64)).shape == (2, 7, 455)


def test_activation_rejects_a_grid_without_full_rank():
    with pytest.raises(ValueError, match="rank"):
        SO3Activation(LMAX, LMAX, icosahedral_group())


def test_constants_survive_dtype_round_trip(grid_I60):
    act = SO3Activation(LMAX, LMAX, grid_I60)
    assert act.to_grid.dtype == torch.float32
    act.double()
    assert torch.equal(act.to_grid, flat_wigner(grid_I60, LMAX).T)
    assert "to_grid" not in act.state_dict()


def test_bad_input_shape():
    with pytest.raises(ValueError, match=r"\(\.\.\., 5, 49\)"):
        S2Conv(5, 4, LMAX)(torch.randn(2, 4, 49))


def test_kernel_is_cached_in_eval_and_follows_the_weights():
    conv = SO3Conv(2, 3, 2).eval()
    x = torch.randn(1, 2, 35)
    with torch.no_grad():
        first = conv(x)
        assert conv.kernel() is conv.kernel()
        conv.weight.mul_(2.0)
        assert torch.allclose(conv(x), 2 * first, atol=1e-5)
    conv.train()
    assert conv.kernel() is not conv.kernel()


@pytest.mark.parametrize("group", ["C8", "I60"])
def test_sampled_conv_is_the_conv_then_the_sampling(group):
    """The folded kernel of ``SO3Conv.sampled`` is the same linear map as sampling after the conv
    (float64), in training mode and from the cache in eval mode, and follows the weights."""
    from isp.geometry.groups import symmetry_group
    from isp.nn.group_sampling import GroupSampler

    torch.manual_seed(0)
    conv = SO3Conv(3, 5, LMAX).double()
    sampler = GroupSampler(symmetry_group(group), LMAX).double()
    x = torch.randn(4, 2, 3, 455, dtype=torch.float64)
    expected = sampler(conv(x))
    assert conv.sampled(x, sampler.wigner).shape == expected.shape == (4, 2, len(sampler.wigner.T), 5)
    assert rel(conv.sampled(x, sampler.wigner), expected) < 1e-12
    conv.eval()
    with torch.no_grad():
        assert rel(conv.sampled(x, sampler.wigner), expected) < 1e-12
        conv.weight.mul_(-0.5)
        assert rel(conv.sampled(x, sampler.wigner), -0.5 * expected) < 1e-12
    with pytest.raises(ValueError, match=r"sampling matrix \(455, \|S\|\)"):
        conv.sampled(x, sampler.wigner[:49])
