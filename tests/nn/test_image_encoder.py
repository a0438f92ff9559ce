"""C8 equivariance of the image encoder: exact for torch.rot90, approximate (printed) for 45 degrees."""

import math

import pytest
import torch

from isp.nn.image_encoder import (
    GROUP_ORDER,
    C8ImageEncoder,
    FieldNorm,
    InvariantConv,
    LiftingConv,
    RegularConv,
    steerable_basis,
)

TINY = (2, 2, 3, 3, 4)


def relative(a: torch.Tensor, b: torch.Tensor) -> float:
    return ((a - b).norm() / b.norm()).item()


def roll_fields(x: torch.Tensor, shift: int) -> torch.Tensor:
    """Cyclic shift of the 8 channels of every regular field: (B, 8F, H, W) -> same."""
    b, c, h, w = x.shape
    return x.view(b, c // GROUP_ORDER, GROUP_ORDER, h, w).roll(shift, dims=2).view(b, c, h, w)


def smooth_image(size: int, angle: float, width: float | None = None, seed: int = 1) -> torch.Tensor:
    """(1, 3, S, S) sum of Gaussian blobs inside a disc, rotated by ``angle`` in torch.rot90's sense."""
    g = torch.Generator().manual_seed(seed)
    width = size / 10 if width is None else width
    centres = (torch.rand(6, 2, generator=g, dtype=torch.float64) - 0.5) * min(size * 0.5, 8 * width)
    amplitude = torch.rand(3, 6, generator=g, dtype=torch.float64)
    offsets = torch.arange(size, dtype=torch.float64) - (size - 1) / 2
    dy, dx = torch.meshgrid(offsets, offsets, indexing="ij")
    c, s = math.cos(angle), math.sin(angle)
    ry, rx = c * dy + s * dx, -s * dy + c * dx  # r^-1 y, the convention of steerable_basis
    blobs = torch.exp(
        -((ry[None] - centres[:, 0, None, None]) ** 2 + (rx[None] - centres[:, 1, None, None]) ** 2) / (2 * width**2)
    )
    disc = torch.sigmoid((0.45 * size - torch.sqrt(dy**2 + dx**2)) / 1.5)
    return (torch.einsum("ck,kyx->cyx", amplitude, blobs) * disc)[None]


def test_smooth_image_rotation_matches_rot90():
    assert relative(smooth_image(20, math.pi / 2), torch.rot90(smooth_image(20, 0.0), 1, (-2, -1))) < 1e-12


def test_basis_is_rotated_by_rot90_and_normalised():
    for k in (1, 3, 5):
        basis = steerable_basis(k)
        assert basis.shape[:1] == (8,) and basis.dtype == torch.float64
        for j in range(8):
            assert torch.equal(basis[(j + 2) % 8], torch.rot90(basis[j], 1, (-2, -1)))
        assert torch.allclose(basis[0].flatten(1).norm(dim=1), torch.ones(basis.shape[1], dtype=torch.float64))
        # linearly independent on the pixel grid
        assert torch.linalg.matrix_rank(basis[0].flatten(1)) == basis.shape[1]
    assert [steerable_basis(k).shape[1] for k in (1, 3, 5)] == [1, 6, 11]


@pytest.mark.parametrize(
    "layer, fields_in, fields_out",
    [
        (lambda g: LiftingConv(3, 2, 5, generator=g), False, True),
        (lambda g: RegularConv(2, 3, 3, padding=1, generator=g), True, True),
        (lambda g: RegularConv(2, 3, 1, bias=False, generator=g), True, True),
        (lambda g: InvariantConv(2, 5, 3, generator=g), True, False),
        (lambda g: FieldNorm(2), True, True),
    ],
)
def test_layers_commute_with_rot90(layer, fields_in, fields_out, generator):
    module = layer(generator).double()
    for p in module.parameters():  # non-zero biases, so the bias layout is tested too
        p.data.normal_(generator=generator)
    x = torch.randn(2, 16 if fields_in else 3, 12, 12, generator=generator, dtype=torch.float64)
    y = module(x)
    for k in range(4):
        x_rot = torch.rot90(roll_fields(x, 2 * k) if fields_in else x, k, (-2, -1))
        expected = torch.rot90(roll_fields(y, 2 * k) if fields_out else y, k, (-2, -1))
        assert relative(module(x_rot), expected) <= 1e-12
    # and not equivariant with a wrong channel shift
    if fields_out:
        x_rot = torch.rot90(roll_fields(x, 2) if fields_in else x, 1, (-2, -1))
        assert relative(module(x_rot), torch.rot90(roll_fields(y, 3), 1, (-2, -1))) > 1e-2


@pytest.mark.parametrize("field_norm, activation", [(False, "relu"), (True, "relu"), (False, "elu")])
@pytest.mark.parametrize("size", [44, 46])  # 46 takes the odd-size pooling path (42 -> 21 -> 11 -> 6)
def test_encoder_is_exactly_rot90_equivariant(size, field_norm, activation, generator):
    encoder = C8ImageEncoder(
        TINY, out_channels=6, generator=generator, field_norm=field_norm, activation=activation
    ).double()
    for module in encoder.modules():  # trained-looking norms: per-field scales and shifts not 1 and 0
        if isinstance(module, FieldNorm):
            module.weight.data.uniform_(0.5, 1.5, generator=generator)
            module.bias.data.normal_(0.0, 0.3, generator=generator)
    image = torch.rand(2, 3, size, size, generator=generator, dtype=torch.float64)
    out = encoder(image)
    assert out.shape == (2, 6, C8ImageEncoder.output_size(size), C8ImageEncoder.output_size(size))
    assert out.abs().sum() > 0
    errors = [relative(encoder(torch.rot90(image, k, (-2, -1))), torch.rot90(out, k, (-2, -1))) for k in range(4)]
    print(
        f"\nC8 encoder (field_norm={field_norm}, {activation}), image {size}x{size}, rot90 k=0..3 relative error: "
        f"{[f'{e:.1e}' for e in errors]}"
    )
    assert max(errors) <= 1e-10
    # a test that can fail: the output is not invariant to rotation without the spatial turn
    assert relative(encoder(torch.rot90(image, 1, (-2, -1))), out) > 1e-3


def test_field_norm_normalises_each_field_over_its_channels_and_pixels(generator):
    norm = FieldNorm(3).double()
    x = 5.0 + 2.0 * torch.randn(2, 24, 6, 6, generator=generator, dtype=torch.float64)
    fields = norm(x).view(2, 3, -1)
    assert torch.allclose(fields.mean(-1), torch.zeros(2, 3, dtype=torch.float64), atol=1e-12)
    assert torch.allclose(fields.var(-1, unbiased=False), torch.ones(2, 3, dtype=torch.float64), atol=1e-4)
    norm.weight.data = torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
    norm.bias.data = torch.tensor([0.0, -1.0, 1.0], dtype=torch.float64)
    fields = norm(x).view(2, 3, -1)
    assert torch.allclose(fields.mean(-1), norm.bias.data.expand(2, 3), atol=1e-12)
    assert torch.allclose(fields.std(-1, unbiased=False), norm.weight.data.expand(2, 3), atol=1e-4)


def _live_fraction(out: torch.Tensor) -> torch.Tensor:
    """(B, C, s, s) ReLU outputs -> per channel, the fraction of (sample, cell) entries above zero."""
    return (out > 0).double().mean((0, 2, 3))


def test_field_norm_keeps_the_narrow_encoders_outputs_alive():
    """Bright, low-contrast images (like a wrist camera over a table) through a 2-field encoder: without
    the norm, most of the 8 invariant outputs take one sign for every input (dead behind the ReLU or
    linear); with it, every output is positive on some inputs and zero on others, at every seed."""
    g = torch.Generator().manual_seed(7)
    images = (0.85 + 0.1 * torch.randn(32, 3, 48, 48, generator=g)).clamp(0, 1)
    images += 0.15 * torch.cat([smooth_image(48, 0.3 * k, seed=k) for k in range(32)])
    stuck = {}
    for field_norm in (False, True):
        stuck[field_norm] = []
        for seed in range(4):
            torch.manual_seed(seed)
            encoder = C8ImageEncoder((2, 2, 2, 2, 2), out_channels=8, field_norm=field_norm)
            with torch.no_grad():
                live = _live_fraction(encoder(images))
            stuck[field_norm].append(int(((live < 0.05) | (live > 0.95)).sum()))
    print(f"\noutputs of 8 stuck at one sign, seeds 0-3: without FieldNorm {stuck[False]}, with {stuck[True]}")
    assert max(stuck[True]) == 0
    assert sum(stuck[False]) >= 8


def test_45_degree_error_is_reported(generator):
    """45-degree turns are not pixel permutations: report the error on a smooth image (not asserted tight)."""
    torch.manual_seed(0)
    lift = LiftingConv(3, 4, 5, generator=generator).double()
    image = torch.cat([smooth_image(41, 0.0, width=1.5, seed=s) for s in range(4)])
    turned = torch.cat([smooth_image(41, math.pi / 4, width=1.5, seed=s) for s in range(4)])
    y, y_turned = lift(image)[..., 18, 18, None, None], lift(turned)[..., 18, 18, None, None]
    # the centre pixel (fixed by every turn) of a 45-degree-rotated field has its channels shifted by one
    errors = {shift: relative(y_turned, roll_fields(y, shift)) for shift in range(8)}
    print(
        f"\nlifting layer, 45-degree turn, centre-pixel error by channel shift: "
        f"{ {k: round(v, 3) for k, v in errors.items()} }"
    )
    assert min(errors, key=errors.get) == 1
    assert errors[1] > 1e-2  # but not exactly: a 45-degree turn of a pixel grid resamples (measured 0.044)

    encoder = C8ImageEncoder(TINY, out_channels=6, generator=generator).double()
    image, turned = smooth_image(76, 0.0), smooth_image(76, math.pi / 4)
    out, out_turned = encoder(image), encoder(turned)
    error_45 = relative(out_turned[..., 3, 3], out[..., 3, 3])  # the centre cell is fixed by any turn
    error_90 = relative(encoder(smooth_image(76, math.pi / 2))[..., 3, 3], out[..., 3, 3])
    print(
        f"C8 encoder on a smooth 76x76 image, centre cell of the invariant map: "
        f"45-degree relative error {error_45:.2e}, 90-degree {error_90:.1e}"
    )
    assert error_90 < 1e-10
    assert 1e-3 < error_45 < 0.2  # 45 degrees is outside C4's exact pixel permutations (measured 0.028)


@pytest.mark.parametrize("pools,size,side", [(2, 48, 9), (1, 46, 19), (0, 36, 30)])
def test_fewer_pools_give_a_finer_map_and_stay_exactly_rot90_equivariant(pools, size, side, generator):
    encoder = C8ImageEncoder(TINY, out_channels=6, generator=generator, pools=pools).double()
    image = torch.rand(2, 3, size, size, generator=generator, dtype=torch.float64)
    out = encoder(image)
    assert out.shape[-2:] == (side, side) == (C8ImageEncoder.output_size(size, pools),) * 2
    errors = [relative(encoder(torch.rot90(image, k, (-2, -1))), torch.rot90(out, k, (-2, -1))) for k in range(4)]
    assert max(errors) <= 1e-10
    assert relative(encoder(torch.rot90(image, 1, (-2, -1))), out) > 1e-3
    with pytest.raises(ValueError, match="pools"):
        C8ImageEncoder(TINY, out_channels=6, pools=4)


def test_output_sizes_and_paper_parameters():
    """Paper-size forward shapes are checked in test_sphere.py (through the whole encoder)."""
    assert [C8ImageEncoder.output_size(s) for s in (76, 84, 224, 44)] == [7, 8, 26, 3]
    assert sum(p.numel() for p in C8ImageEncoder().parameters()) == 4_536_800
    tiny = C8ImageEncoder(TINY, out_channels=2)
    with torch.no_grad():
        for size in (84, 224):
            assert tiny(torch.rand(1, 3, size, size)).shape[-1] == C8ImageEncoder.output_size(size)


def test_filter_cache_in_eval_follows_the_weights(generator):
    encoder = C8ImageEncoder(TINY, out_channels=6, generator=generator).double()
    image = torch.rand(1, 3, 44, 44, generator=generator, dtype=torch.float64)
    reference = encoder(image)
    encoder.eval()
    with torch.no_grad():
        assert torch.equal(encoder(image), reference)
        assert encoder.head._cache is not None
        cached_kernel = encoder.head._cache[1]
        assert torch.equal(encoder(image), reference) and encoder.head._cache[1] is cached_kernel
        encoder.head.weight.mul_(2.0)  # an optimiser step or load_state_dict changes weights in place
        changed = encoder(image)
    assert not torch.allclose(changed, reference)
    encoder.train()
    assert torch.allclose(encoder(image), changed, rtol=1e-12, atol=0)
    assert encoder.head._cache is None


def test_gradients_reach_every_parameter(generator):
    encoder = C8ImageEncoder(TINY, out_channels=6, generator=generator)
    encoder(torch.rand(2, 3, 44, 44, generator=generator)).square().sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in encoder.parameters())


def test_bad_input_is_a_clear_error():
    encoder = C8ImageEncoder(TINY, out_channels=6)
    with pytest.raises(ValueError, match="square"):
        encoder(torch.rand(1, 3, 44, 40))
    with pytest.raises(ValueError, match="too small"):
        encoder(torch.rand(1, 3, 20, 20))
    with pytest.raises(ValueError, match="5 positive"):
        C8ImageEncoder((4, 4, 4))
