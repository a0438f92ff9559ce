"""The conditional temporal 1-D U-Net of Diffusion Policy, with FiLM conditioning.

Layout (Chi et al., Diffusion Policy): the diffusion step k is embedded by a sinusoidal code
(``step_embed_dim`` = 128) and an MLP; it is concatenated with the global condition c to a
vector z. Every residual block is

    h = Block(x);  h = gamma(z) * h + beta(z);  h = Block(h);  out = h + Res(x)

with ``Block = Conv1d(kernel) -> GroupNorm(8) -> Mish`` and ``(gamma, beta) = Linear(Mish(z))``
(FiLM). The encoder has two residual blocks per level and a stride-2 convolution between
levels; the decoder has one level fewer, each concatenating the encoder output of the same
resolution (skip connection) and ending in a stride-2 transposed convolution; a final block and
a 1x1 convolution map back to the input channels.

Sequences are batch-first and time-second: ``sample`` is (N, horizon, input_dim). N may be
B * |S| (one sequence per group element) as in ISP; the FiLM parameters are computed once per
forward pass for all N sequences together.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn


class Mish(nn.Module):
    """``x tanh(softplus(x))``, the function of ``nn.Mish``, from three vectorised ops: ATen's fused Mish
    is 1.5x slower in forward + backward on a CPU (a (1920, 16, 16) batch on 2 cores: 4.1 against
    2.7 ms)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.tanh(F.softplus(x))


class SinusoidalStepEmbedding(nn.Module):
    """(N,) steps -> (N, dim): [sin(k w_i), cos(k w_i)], w_i = 10000^(-i / (dim/2 - 1))."""

    def __init__(self, dim: int):
        super().__init__()
        if dim % 2 or dim < 4:
            raise ValueError(f"step embedding dim must be even and >= 4, got {dim}")
        half = dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float64) / (half - 1))
        self.register_buffer("freqs", freqs.float(), persistent=False)

    def forward(self, step: torch.Tensor) -> torch.Tensor:
        angles = step.to(self.freqs.dtype)[:, None] * self.freqs[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class Conv1dBlock(nn.Module):
    """(N, C_in, L) -> (N, C_out, L): Conv1d (same padding) -> GroupNorm -> Mish."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, n_groups: int = 8):
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(in_channels, out_channels, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, out_channels),
            Mish(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)


class ConditionalResidualBlock1D(nn.Module):
    """(N, C_in, L), cond (N, D) -> (N, C_out, L); FiLM (scale and bias) between the two blocks."""

    def __init__(self, in_channels: int, out_channels: int, cond_dim: int, kernel_size: int, n_groups: int = 8):
        super().__init__()
        self.out_channels = out_channels
        self.block1 = Conv1dBlock(in_channels, out_channels, kernel_size, n_groups)
        self.block2 = Conv1dBlock(out_channels, out_channels, kernel_size, n_groups)
        self.film = nn.Sequential(Mish(), nn.Linear(cond_dim, 2 * out_channels))
        self.residual = nn.Conv1d(in_channels, out_channels, 1) if in_channels != out_channels else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        scale, bias = self.film(cond).unsqueeze(-1).chunk(2, dim=1)  # each (N, C_out, 1)
        h = self.block1(x)
        h = torch.addcmul(bias, scale, h)
        h = self.block2(h)
        return h + self.residual(x)


class ConditionalUnet1D(nn.Module):
    """Noise-prediction network eps(sample, k, c).

    Args:
        input_dim: channels of one time step of the sample (10 for an absolute action).
        global_cond_dim: size of the condition vector c (0 for none).
        down_dims: channels per level; the horizon must be divisible by 2^(len(down_dims) - 1).
        kernel_size: temporal kernel of every convolution block.
        n_groups: GroupNorm groups.
        step_embed_dim: size of the sinusoidal diffusion-step embedding.

    forward: sample (N, horizon, input_dim), timestep (N,) or scalar int, global_cond (N, D)
    -> (N, horizon, input_dim).
    """

    def __init__(
        self,
        input_dim: int,
        global_cond_dim: int = 0,
        down_dims: Sequence[int] = (256, 512, 1024),
        kernel_size: int = 5,
        n_groups: int = 8,
        step_embed_dim: int = 128,
    ):
        super().__init__()
        down_dims = tuple(int(d) for d in down_dims)
        if not down_dims:
            raise ValueError("down_dims must name at least one level")
        bad = [d for d in down_dims if d % n_groups]
        if bad:
            raise ValueError(f"down_dims {down_dims}: every entry must be divisible by n_groups={n_groups}")
        self.input_dim = input_dim
        self.global_cond_dim = global_cond_dim
        self.down_dims = down_dims
        self.step_embedding = nn.Sequential(
            SinusoidalStepEmbedding(step_embed_dim),
            nn.Linear(step_embed_dim, 4 * step_embed_dim),
            Mish(),
            nn.Linear(4 * step_embed_dim, step_embed_dim),
        )
        cond_dim = step_embed_dim + global_cond_dim

        def block(c_in: int, c_out: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(c_in, c_out, cond_dim, kernel_size, n_groups)

        dims = (input_dim, *down_dims)
        levels = list(zip(dims[:-1], dims[1:]))
        self.down = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(levels):
            last = i == len(levels) - 1
            self.down.append(
                nn.ModuleList(
                    [
                        block(c_in, c_out),
                        block(c_out, c_out),
                        nn.Conv1d(c_out, c_out, 3, stride=2, padding=1) if not last else nn.Identity(),
                    ]
                )
            )
        self.mid = nn.ModuleList([block(down_dims[-1], down_dims[-1]), block(down_dims[-1], down_dims[-1])])
        self.up = nn.ModuleList()
        for c_in, c_out in reversed(levels[1:]):
            self.up.append(
                nn.ModuleList(
                    [
                        block(2 * c_out, c_in),
                        block(c_in, c_in),
                        nn.ConvTranspose1d(c_in, c_in, 4, stride=2, padding=1),
                    ]
                )
            )
        self.final = nn.Sequential(
            Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups), nn.Conv1d(down_dims[0], input_dim, 1)
        )

    @property
    def temporal_factor(self) -> int:
        """The horizon must be a multiple of this (one halving per downsampling)."""
        return 2 ** (len(self.down_dims) - 1)

    def forward(
        self, sample: torch.Tensor, timestep: torch.Tensor | int, global_cond: torch.Tensor | None = None
    ) -> torch.Tensor:
        if sample.ndim != 3 or sample.shape[-1] != self.input_dim:
            raise ValueError(
                f"ConditionalUnet1D: sample must be (N, horizon, {self.input_dim}), got {tuple(sample.shape)}"
            )
        N, L = sample.shape[0], sample.shape[1]
        if L % self.temporal_factor:
            raise ValueError(
                f"ConditionalUnet1D: horizon {L} is not divisible by {self.temporal_factor} (down_dims {self.down_dims})"
            )
        timestep = torch.as_tensor(timestep, device=sample.device)
        if timestep.ndim == 0:
            timestep = timestep.expand(N)
        cond = self.step_embedding(timestep).to(sample.dtype)
        if self.global_cond_dim:
            if global_cond is None or tuple(global_cond.shape) != (N, self.global_cond_dim):
                got = None if global_cond is None else tuple(global_cond.shape)
                raise ValueError(f"ConditionalUnet1D: global_cond must be ({N}, {self.global_cond_dim}), got {got}")
            cond = torch.cat([cond, global_cond], dim=-1)
        x = sample.transpose(1, 2)  # (N, C, L)
        skips = []
        for i, (res1, res2, downsample) in enumerate(self.down):
            x = res2(res1(x, cond), cond)
            if i:  # the full-resolution level has no partner in the decoder (as in Diffusion Policy)
                skips.append(x)
            x = downsample(x)
        for res in self.mid:
            x = res(x, cond)
        for res1, res2, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = upsample(res2(res1(x, cond), cond))
        return self.final(x).transpose(1, 2)
