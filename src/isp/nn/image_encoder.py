"""C8-equivariant CNN on images, ending in rotation-invariant channels (our own group convolutions).

Fields. A *regular field* of the cyclic group C8 is a block of 8 channels ``f_j(x)``, j in Z8, one per
rotation by ``j * 45`` degrees. The generator ``r`` (a 45-degree turn in the sense of ``torch.rot90``
with ``dims=(-2, -1)``, counter-clockwise as an image is displayed with row 0 on top) acts on an
image as ``(r I)(x) = I(r^-1 x)`` and on a regular field as ``(r f)_j(x) = f_{j-1}(r^-1 x)``: the
pixels rotate and the 8 channels shift cyclically by one. So ``torch.rot90(image, k)`` (= r^(2k))
gives ``torch.rot90(features, k)`` with every field's channels rolled by ``2k``.

Kernels. A base kernel ``psi`` is a learned combination of a fixed steerable basis: Gaussian rings
of radius rho = 0, 1, ..., (k-1)/2 (width 0.6 pixel) times circular harmonics cos/sin(m theta),
band-limited against aliasing: m = 0 at the centre, m <= 2 on the outer ring and
m <= 2 rho - (rho + 1) mod 2 on inner rings (escnn's default cut-off; 6 functions for 3x3, 11 for
5x5). The rotated copies ``psi(r^-j y)`` are the same continuous functions sampled at rotated pixel
offsets, computed once for 0 and 45 degrees; the other six are ``torch.rot90`` of those two, so
90-degree rotations are exact permutations of pixels and the network commutes with ``torch.rot90``
up to floating-point summation order. 45-degree turns are only approximate (a pixel grid has no
45-degree symmetry). Group convolutions (cross-correlation, ``out(x) = sum_y K(y) f(x + y)``):

* lifting, trivial -> regular:   ``K_i(y) = psi(r^-i y)``;
* regular -> regular:            ``K_{i,j}(y) = psi_{j-i}(r^-i y)`` (8 base kernels per field pair);
* regular -> trivial (invariant): ``K_j(y) = psi(r^-j y)``, summed over j.

Biases are one per regular field (constant over its 8 channels). ReLU and max-pooling act pointwise,
which keeps regular fields equivariant; so does any other pointwise nonlinearity (``activation="elu"``:
``x`` for x > 0, ``exp(x) - 1`` below, whose gradient never vanishes, so no field or output can
die). The published encoder has no normalisation layers;
``field_norm=True`` adds a :class:`FieldNorm` (GroupNorm with one group per field) before every ReLU
of the trunk and before the invariant head, which keeps narrow encoders alive (see :class:`FieldNorm`).

Architecture (published sizes, ``channels=(16, 16, 32, 64, 128)`` regular fields, 1024 outputs):
lifting 5x5 conv (no padding) -> ReLU -> [2 residual blocks of 3x3 convs (padding 1)] x 4 stages
with 2x2 max-pooling after stages 1-3 -> invariant 3x3 conv (no padding) -> ReLU. A 76x76 image gives
72 -> 36 -> 18 -> 9 -> 7, i.e. ``(B, 1024, 7, 7)``. Other square sizes work: a map of odd size is
pooled with a 3x3 window, stride 2, padding 1 (also symmetric under rot90), so ``output_size(s) =
ceil(ceil(ceil((s - 4) / 2) / 2) / 2) - 2``: 84 -> 8, 224 -> 26, 44 -> 3. ``pools`` < 3 pools after
the first ``pools`` stages only, for a finer output map (48 -> 9 with 2 pools instead of 4 with 3).

The expanded filter bank is rebuilt at every forward while training or while gradients are on, and
cached (keyed on the weights' version, dtype and device) under ``torch.no_grad()`` in eval mode.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import nn

GROUP_ORDER = 8
_RING_WIDTH = 0.6
#: the pointwise nonlinearities of the CNN (the published one: relu)
ENCODER_ACTIVATIONS: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {"relu": F.relu, "elu": F.elu}


def encoder_activation(name: str) -> Callable[[torch.Tensor], torch.Tensor]:
    """The pointwise function called ``name`` in :data:`ENCODER_ACTIVATIONS` (ValueError otherwise)."""
    if name not in ENCODER_ACTIVATIONS:
        raise ValueError(f"encoder activation {name!r} is not one of {', '.join(ENCODER_ACTIVATIONS)}")
    return ENCODER_ACTIVATIONS[name]


def _max_frequency(rho: int, outer: int) -> int:
    """Highest circular harmonic on ring ``rho``: 0 at the centre, 2 on the outer ring, else 2 rho - (rho + 1) % 2."""
    return 0 if rho == 0 else min(2 * rho, 2 if rho == outer else 2 * rho - (rho + 1) % 2)


def steerable_basis(kernel_size: int, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """Band-limited steerable basis rotated by the 8 elements of C8: ``(8, n_basis, k, k)``.

    Entry ``[j, b]`` is basis function ``b`` sampled at ``r^-j y`` for the pixel offsets ``y`` (so it
    is the function rotated by ``j * 45`` degrees in the sense of ``torch.rot90``). Entries j = 0, 1
    are sampled analytically; ``[2q + s] = rot90([s], q)``. Each function has unit L2 norm at j = 0.
    """
    if kernel_size < 1 or kernel_size % 2 == 0:
        raise ValueError(f"kernel_size must be a positive odd number, got {kernel_size}")
    half = (kernel_size - 1) // 2
    offsets = torch.arange(-half, half + 1, dtype=torch.float64)
    dy, dx = torch.meshgrid(offsets, offsets, indexing="ij")  # (row, column) offsets

    def sample(angle: float) -> torch.Tensor:
        c, s = math.cos(angle), math.sin(angle)
        # r^-1 y for the rotation that torch.rot90 performs (angle pi/2 reproduces rot90 exactly)
        ry, rx = c * dy + s * dx, -s * dy + c * dx
        radius = torch.sqrt(ry**2 + rx**2)
        theta = torch.atan2(ry, rx)
        functions = []
        for rho in range(half + 1):
            ring = torch.exp(-((radius - rho) ** 2) / (2 * _RING_WIDTH**2))
            functions.append(ring)
            for m in range(1, _max_frequency(rho, half) + 1):
                off_centre = (radius > 1e-9).to(torch.float64)  # angular functions vanish at y = 0
                functions.append(ring * torch.cos(m * theta) * off_centre)
                functions.append(ring * torch.sin(m * theta) * off_centre)
        return torch.stack(functions)

    base = sample(0.0)
    norms = base.flatten(1).norm(dim=1)[:, None, None]
    half_turn = sample(math.pi / 4)
    rotated = [torch.rot90(b, q, dims=(-2, -1)) for q in range(4) for b in (base, half_turn)]
    return (torch.stack(rotated) / norms).to(dtype)


class _C8Conv(nn.Module):
    """Base of the three group convolutions: learned coefficients over a fixed rotated basis.

    Expanding the kernel is one matrix product, ``weight (rows, n_coeff) @ expansion (n_coeff, n_cols)``,
    and a reshape; ``expansion`` is a buffer built from :func:`steerable_basis` at construction.
    """

    def __init__(
        self,
        weight_shape: tuple[int, ...],
        expansion: torch.Tensor,
        n_basis: int,
        padding: int,
        fan_in: int,
        n_bias: int | None,
        generator: torch.Generator | None,
    ) -> None:
        super().__init__()
        # float64 (cast at use), so a model converted to float64 has exact constants
        self.register_buffer("expansion", expansion.double(), persistent=False)
        self.padding = padding
        # He initialisation of the expanded kernel, sum over inputs and pixels of K^2 ~ 2 (the basis
        # functions have unit norm, so every coefficient adds its square once per input channel).
        std = math.sqrt(2.0 / (fan_in * n_basis))
        self.weight = nn.Parameter(torch.randn(*weight_shape, generator=generator) * std)
        self.bias = None if n_bias is None else nn.Parameter(torch.zeros(n_bias))
        self._cache: tuple[tuple, torch.Tensor, torch.Tensor | None] | None = None

    def _rescale_to_he(self, gain: float = 1.0) -> None:
        """Scale the coefficients so the EXPANDED kernel has He power: mean over outputs of
        sum_(inputs, pixels) K^2 = 2 gain^2. The basis functions overlap, so the coefficient-space
        estimate alone lets the signal grow about 1.7x per layer; one scalar keeps equivariance."""
        with torch.no_grad():
            kernel, _ = self.expand()
            power = kernel.double().pow(2).flatten(1).sum(1).mean()
            self.weight.mul_(gain * math.sqrt(2.0 / float(power)))

    def _product(self) -> torch.Tensor:
        """``(rows, n_cols)``: the weight rows (first two weight dims) times the expansion."""
        return self.weight.flatten(0, 1).flatten(1) @ self.expansion.to(self.weight.dtype)

    def expand(self) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The full conv2d kernel ``(out_ch, in_ch, k, k)`` and bias ``(out_ch,)`` (or None)."""
        raise NotImplementedError

    def _field_bias(self) -> torch.Tensor | None:
        return None if self.bias is None else self.bias.repeat_interleave(GROUP_ORDER)

    def filters(self) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``expand()``, cached in eval mode under ``torch.no_grad()`` until the weights change."""
        if self.training or torch.is_grad_enabled():
            return self.expand()
        key = tuple((t._version, t.data_ptr()) for t in (self.weight, self.bias) if t is not None)
        key += (self.weight.dtype, self.weight.device)
        if self._cache is None or self._cache[0] != key:
            self._cache = (key, *self.expand())
        return self._cache[1], self._cache[2]

    def train(self, mode: bool = True) -> _C8Conv:
        self._cache = None
        return super().train(mode)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        kernel, bias = self.filters()
        return F.conv2d(x, kernel, bias, padding=self.padding)


class LiftingConv(_C8Conv):
    """``in_channels`` trivial channels -> ``out_fields`` regular fields: (B, C, H, W) -> (B, 8 F, H', W').

    ``K[(o, i), c] = sum_b weight[o, c, b] basis[i, b]``.
    """

    def __init__(
        self,
        in_channels: int,
        out_fields: int,
        kernel_size: int,
        padding: int = 0,
        bias: bool = True,
        generator: torch.Generator | None = None,
    ) -> None:
        basis = steerable_basis(kernel_size)  # (i, b, k, k)
        n_basis = basis.shape[1]
        super().__init__(
            (out_fields, in_channels, n_basis),
            basis.transpose(0, 1).flatten(1),
            n_basis,
            padding,
            in_channels,
            out_fields if bias else None,
            generator,
        )
        self.kernel_size = kernel_size
        self._rescale_to_he()

    def expand(self) -> tuple[torch.Tensor, torch.Tensor | None]:
        o, c = self.weight.shape[:2]
        k = self.kernel_size
        kernel = self._product().view(o, c, GROUP_ORDER, k, k).transpose(1, 2)
        return kernel.reshape(o * GROUP_ORDER, c, k, k), self._field_bias()


class RegularConv(_C8Conv):
    """``in_fields`` -> ``out_fields`` regular fields: (B, 8 F_in, H, W) -> (B, 8 F_out, H', W').

    ``K[(o, i), (c, j)] = sum_b weight[o, c, (j - i) mod 8, b] basis[i, b]``.
    """

    def __init__(
        self,
        in_fields: int,
        out_fields: int,
        kernel_size: int,
        padding: int = 0,
        bias: bool = True,
        generator: torch.Generator | None = None,
        gain: float = 1.0,
    ) -> None:
        basis = steerable_basis(kernel_size)  # (i, b, k, k)
        n_basis = basis.shape[1]
        group = torch.arange(GROUP_ORDER)
        # expansion[(d, b), (i, j, y)] = [d == (j - i) mod 8] basis[i, b, y]
        hit = (group[:, None, None] + group[None, :, None]) % GROUP_ORDER == group[None, None, :]  # (d, i, j)
        expansion = torch.einsum("dij,iby->dbijy", hit.to(basis.dtype), basis.flatten(2))
        super().__init__(
            (out_fields, in_fields, GROUP_ORDER, n_basis),
            expansion.reshape(GROUP_ORDER * n_basis, -1),
            n_basis,
            padding,
            in_fields * GROUP_ORDER,
            out_fields if bias else None,
            generator,
        )
        self.kernel_size = kernel_size
        self._rescale_to_he(gain)

    def expand(self) -> tuple[torch.Tensor, torch.Tensor | None]:
        o, c = self.weight.shape[:2]
        k = self.kernel_size
        kernel = self._product().view(o, c, GROUP_ORDER, GROUP_ORDER, k, k).transpose(1, 2)
        return kernel.reshape(o * GROUP_ORDER, c * GROUP_ORDER, k, k), self._field_bias()


class InvariantConv(_C8Conv):
    """``in_fields`` regular fields -> ``out_channels`` invariant channels: (B, 8 F, H, W) -> (B, C, H', W').

    ``K[o, (c, j)] = sum_b weight[o, c, b] basis[j, b]``.
    """

    def __init__(
        self,
        in_fields: int,
        out_channels: int,
        kernel_size: int,
        padding: int = 0,
        generator: torch.Generator | None = None,
    ) -> None:
        basis = steerable_basis(kernel_size)  # (j, b, k, k)
        n_basis = basis.shape[1]
        super().__init__(
            (out_channels, in_fields, n_basis),
            basis.transpose(0, 1).flatten(1),
            n_basis,
            padding,
            in_fields * GROUP_ORDER,
            out_channels,
            generator,
        )
        self.kernel_size = kernel_size
        self._rescale_to_he(0.25)

    def expand(self) -> tuple[torch.Tensor, torch.Tensor | None]:
        o, c = self.weight.shape[:2]
        k = self.kernel_size
        return self._product().view(o, c * GROUP_ORDER, k, k), self.bias


RESIDUAL_GAIN = 0.25


class FieldNorm(nn.Module):
    """Group normalisation with one group per regular field and a per-field affine map:
    ``y_(f, j)(x) = w_f (x_(f, j)(x) - mu_f) / sqrt(var_f + eps) + b_f``, mu_f and var_f over the
    field's 8 channels and all pixels of one sample. Rotating the image (rot90) and rolling a field's
    channels leave mu_f and var_f unchanged, so the layer is exactly equivariant.

    Why: without it, every channel of a field sees the same weights (permuted) and so the same mean
    offset, which for narrow fields fixes the sign of the whole field. In the 2-field encoder of the
    ``small`` presets, at initialisation on lift images, most fields were then either never positive
    (dead: no gradient through their ReLU) or always positive (linear), and 4 of the 8 invariant outputs
    were dead, a different set at every seed (``benchmarks/activation_stats.py``).
    """

    def __init__(self, fields: int, gain: float = 1.0, eps: float = 1e-5) -> None:
        super().__init__()
        self.fields = int(fields)
        self.eps = eps
        self.weight = nn.Parameter(torch.full((self.fields,), float(gain)))
        self.bias = nn.Parameter(torch.zeros(self.fields))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        weight, bias = (t.repeat_interleave(GROUP_ORDER) for t in (self.weight, self.bias))
        return F.group_norm(x, self.fields, weight, bias, self.eps)


class ResidualBlock(nn.Module):
    """``relu(conv3x3(relu(conv3x3(x))) + skip(x))``; skip is identity or a 1x1 regular conv (no bias).
    With ``field_norm``, a :class:`FieldNorm` follows each 3x3 conv (which then has no bias):
    ``relu(n2(conv2(relu(n1(conv1(x))))) + skip(x))``. ``activation`` names the nonlinearity
    (:data:`ENCODER_ACTIVATIONS`)."""

    def __init__(
        self,
        in_fields: int,
        out_fields: int,
        generator: torch.Generator | None = None,
        field_norm: bool = False,
        activation: str = "relu",
    ) -> None:
        super().__init__()
        self.act = encoder_activation(activation)
        bias = not field_norm
        self.conv1 = RegularConv(in_fields, out_fields, 3, padding=1, bias=bias, generator=generator)
        # the residual branch starts small (gain RESIDUAL_GAIN), so the 8 blocks keep the signal scale
        # about constant at initialisation (with field_norm, the second norm's weight carries the gain)
        self.conv2 = RegularConv(
            out_fields,
            out_fields,
            3,
            padding=1,
            bias=bias,
            generator=generator,
            gain=1.0 if field_norm else RESIDUAL_GAIN,
        )
        self.norm1 = FieldNorm(out_fields) if field_norm else nn.Identity()
        self.norm2 = FieldNorm(out_fields, RESIDUAL_GAIN) if field_norm else nn.Identity()
        self.skip = (
            None if in_fields == out_fields else RegularConv(in_fields, out_fields, 1, bias=False, generator=generator)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.norm2(self.conv2(self.act(self.norm1(self.conv1(x)))))
        return self.act(out + (x if self.skip is None else self.skip(x)))


def _pool(x: torch.Tensor) -> torch.Tensor:
    """2x2 max-pool on an even map, 3x3/stride 2/padding 1 on an odd one: both commute with rot90."""
    if x.shape[-1] % 2 == 0:
        return F.max_pool2d(x, 2)
    return F.max_pool2d(x, 3, stride=2, padding=1)


class C8ImageEncoder(nn.Module):
    """C8-equivariant ResNet with invariant output channels: (B, 3, S, S) -> (B, out_channels, s, s).

    ``encoder(torch.rot90(image, k, (-2, -1))) == torch.rot90(encoder(image), k, (-2, -1))`` exactly
    (the output is invariant channels on a map that rotates with the image); a 45-degree rotation of
    the image (not a pixel permutation) is matched only approximately. ``s = output_size(S)``.

    Args:
        channels: regular fields (8 channels each) of the lifting layer and of the 4 stages.
        out_channels: invariant output channels.
        in_channels: image channels (3 for RGB).
        generator: seeds the weight initialisation.
        field_norm: a :class:`FieldNorm` before every ReLU of the trunk and before the head (not in the
            published encoder).
        pools: 2x max-poolings, after stages 1 .. pools (the published encoder: 3).
        activation: the pointwise nonlinearity after the lifting layer, in the blocks and after the
            head (:data:`ENCODER_ACTIVATIONS`; the published encoder: relu).
    """

    def __init__(
        self,
        channels: Sequence[int] = (16, 16, 32, 64, 128),
        out_channels: int = 1024,
        in_channels: int = 3,
        generator: torch.Generator | None = None,
        field_norm: bool = False,
        pools: int = 3,
        activation: str = "relu",
    ) -> None:
        super().__init__()
        channels = tuple(int(c) for c in channels)
        if len(channels) != 5 or min(channels) < 1:
            raise ValueError(f"channels must be 5 positive field counts (lifting + 4 stages), got {channels}")
        if not 0 <= pools <= 3:
            raise ValueError(f"pools must be in 0..3 (poolings after the first stages), got {pools}")
        self.channels = channels
        self.pools = int(pools)
        self.out_channels = int(out_channels)
        self.act = encoder_activation(activation)
        self.lift = LiftingConv(in_channels, channels[0], 5, bias=not field_norm, generator=generator)
        self.lift_norm = FieldNorm(channels[0]) if field_norm else nn.Identity()
        self.stages = nn.ModuleList(
            nn.Sequential(
                ResidualBlock(channels[s], channels[s + 1], generator, field_norm, activation),
                ResidualBlock(channels[s + 1], channels[s + 1], generator, field_norm, activation),
            )
            for s in range(4)
        )
        # the trunk's output is a sum of ReLUs (all positive): centring it keeps the head's outputs from
        # sharing one sign per channel (half of them dead behind the final ReLU)
        self.head_norm = FieldNorm(channels[4]) if field_norm else nn.Identity()
        self.head = InvariantConv(channels[4], self.out_channels, 3, generator=generator)

    @staticmethod
    def output_size(input_size: int, pools: int = 3) -> int:
        """Side of the output map for a square input of side ``input_size`` and ``pools`` poolings."""
        size = input_size - 4
        for _ in range(pools):
            size = (size + 1) // 2
        return size - 2

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """(B, C_in, S, S) -> (B, out_channels, s, s), s = output_size(S, pools)."""
        return self.activations(image)["head"]

    def activations(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        """The output of every nonlinearity, in order: ``lift``, ``stage{s}.block{b}`` (before pooling) and
        ``head`` (the encoder's output); what ``benchmarks/activation_stats.py`` inspects."""
        if image.ndim != 4 or image.shape[-1] != image.shape[-2]:
            raise ValueError(f"C8ImageEncoder: expected square images (B, C, S, S), got {tuple(image.shape)}")
        if self.output_size(image.shape[-1], self.pools) < 1:
            raise ValueError(f"C8ImageEncoder: image side {image.shape[-1]} is too small for {self.pools} poolings")
        # channels-last: oneDNN's convolutions of few channels are faster on it (the C8 CNN of the cpu
        # presets: 18% of its forward + backward on a 2-core CPU); the values are the same function
        x = self.act(self.lift_norm(self.lift(image.contiguous(memory_format=torch.channels_last))))
        out = {"lift": x}
        for index, stage in enumerate(self.stages):
            for b, block in enumerate(stage):
                x = out[f"stage{index}.block{b}"] = block(x)
            if index < self.pools:
                x = _pool(x)
        out["head"] = self.act(self.head(self.head_norm(x)))
        return out


__all__ = [
    "GROUP_ORDER",
    "ENCODER_ACTIVATIONS",
    "encoder_activation",
    "steerable_basis",
    "LiftingConv",
    "RegularConv",
    "InvariantConv",
    "FieldNorm",
    "ResidualBlock",
    "C8ImageEncoder",
]
