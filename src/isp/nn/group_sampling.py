"""From SO(3) Fourier space to the elements of a sampling set S and back to world vectors.

* :class:`GroupSampler` - inverse SO(3) Fourier transform on S as one fixed (|S|, so3_dim) matrix:
  ``f(s) = sum_l sqrt(2l+1) <F^l, D^l(s)>``. If S is closed under H (``H S = S``), rotating the
  signal by h in H permutes the samples: ``f(h^-1 s)``.
* :class:`IrrepsEmbedding` - equivariant linear map from scalars (0e) and vectors (1e) to lmax-1
  SO(3) coefficients: ``F^0[o] = sum_a W0[o, a] s_a + b[o]``, ``F^1[o]_{mn} = sum_b v_b[m] W1[o, b, n]``
  (every equivariant linear map has this form: each column of F^1 is a vector).
* :class:`IrrepsToSO3` - :class:`IrrepsEmbedding` followed by an SO(3) activation that lifts
  the lmax-1 signal to lmax (the proprioception and the noisy-action embeddings of ISP).
* :class:`FrameDecoder` - per-element outputs ``u(s)`` (scalars, and vectors in the local frame of
  s) -> world quantities ``scalars = mean_s u_scal(s)``, ``vectors = mean_s s u_vec(s)``. For
  ``u'(s) = u(h^-1 s)`` (the H-permuted input) the output becomes (scalars, h vectors): exactly
  equivariant.
* :func:`vectors_to_frames` / :func:`frames_to_vectors` - a world vector in the local frames of the
  elements of S (``s^T v``, the regular-representation lift used by EquiDiff) and back
  (``mean_s s u(s)``, which inverts the lift).

For EquiDiff (C8, H2): ``vectors_to_frames(v, cyclic_group_z(8))`` lifts positions and rotation
columns to the 8 group elements, :class:`FrameDecoder` maps the per-element U-Net output back;
the group matrices come from :mod:`isp.geometry.groups`.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from isp.geometry.harmonics import flat_wigner, so3_dim
from isp.nn.spherical_conv import ExactConstants, SO3Activation

__all__ = [
    "GroupSampler",
    "IrrepsEmbedding",
    "IrrepsToSO3",
    "FrameDecoder",
    "vectors_to_frames",
    "frames_to_vectors",
]


def vectors_to_frames(vectors: torch.Tensor, S: torch.Tensor) -> torch.Tensor:
    """(..., 3) world vectors, S (|S|, 3, 3) -> (..., |S|, 3) = s^T v, the vector in the frame of s."""
    return torch.einsum("sji,...j->...si", S.to(vectors), vectors)


def frames_to_vectors(local: torch.Tensor, S: torch.Tensor) -> torch.Tensor:
    """(..., |S|, 3) local-frame vectors -> (..., 3) = mean_s s u(s) (inverse of :func:`vectors_to_frames`)."""
    return torch.einsum("sij,...sj->...i", S.to(local), local) / S.shape[0]


class GroupSampler(ExactConstants):
    """(..., C, so3_dim(lmax)) Fourier coefficients -> (..., |S|, C) values on the elements of S."""

    def __init__(self, S: torch.Tensor, lmax: int):
        super().__init__()
        self.lmax, self.n_elements = lmax, len(S)
        self.register_constant("wigner", flat_wigner(S.to(torch.float64), lmax).T.contiguous())  # (so3_dim, |S|)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-1] != so3_dim(self.lmax):
            raise ValueError(f"GroupSampler: expected input (..., C, {so3_dim(self.lmax)}), got {tuple(x.shape)}")
        return (x @ self.wigner).transpose(-1, -2)

    def extra_repr(self) -> str:
        return f"|S|={self.n_elements}, lmax={self.lmax}"


class IrrepsEmbedding(nn.Module):
    """scalars (..., n_scalars), vectors (..., n_vectors, 3) -> (..., channels, 10) lmax-1 SO(3) coefficients.

    Initialised so that each output block has about unit power for unit-size inputs.
    """

    def __init__(self, n_scalars: int, n_vectors: int, channels: int, bias: bool = True):
        super().__init__()
        self.n_scalars, self.n_vectors, self.channels = n_scalars, n_vectors, channels
        self.scalar_weight = nn.Parameter(torch.randn(channels, n_scalars) / math.sqrt(max(n_scalars, 1)))
        self.vector_weight = nn.Parameter(torch.randn(channels, n_vectors, 3) / math.sqrt(3 * max(n_vectors, 1)))
        self.bias = nn.Parameter(torch.zeros(channels)) if bias else None

    def forward(self, scalars: torch.Tensor, vectors: torch.Tensor) -> torch.Tensor:
        if scalars.shape[-1] != self.n_scalars or vectors.shape[-2:] != (self.n_vectors, 3):
            raise ValueError(
                f"IrrepsEmbedding: expected scalars (..., {self.n_scalars}) and vectors (..., {self.n_vectors}, 3), "
                f"got {tuple(scalars.shape)} and {tuple(vectors.shape)}"
            )
        f0 = scalars @ self.scalar_weight.T  # (..., C)
        if self.bias is not None:
            f0 = f0 + self.bias
        f1 = torch.einsum("...bm,obn->...omn", vectors, self.vector_weight)  # (..., C, 3, 3)
        return torch.cat([f0[..., None], f1.flatten(-2)], -1)


class IrrepsToSO3(nn.Module):
    """scalars, vectors -> (..., channels, so3_dim(lmax)): :class:`IrrepsEmbedding` then an SO(3) activation
    evaluated on ``grid`` (a union of H-orbits) and fitted at lmax."""

    def __init__(
        self, n_scalars: int, n_vectors: int, channels: int, lmax: int, grid: torch.Tensor, activation: str = "relu"
    ):
        super().__init__()
        self.embed = IrrepsEmbedding(n_scalars, n_vectors, channels)
        self.act = SO3Activation(1, lmax, grid, activation)

    def forward(self, scalars: torch.Tensor, vectors: torch.Tensor) -> torch.Tensor:
        return self.act(self.embed(scalars, vectors))


class FrameDecoder(ExactConstants):
    """(..., |S|, n_scalars + 3 n_vectors) per-element outputs -> scalars (..., n_scalars), vectors (..., n_vectors, 3).

    The per-element layout is ``[scalars, v_1 (3), ..., v_n (3)]``, vectors in the frame of s.
    """

    def __init__(self, S: torch.Tensor, n_scalars: int, n_vectors: int):
        super().__init__()
        self.n_scalars, self.n_vectors = n_scalars, n_vectors
        self.register_constant("S", S.to(torch.float64))

    @property
    def in_features(self) -> int:
        return self.n_scalars + 3 * self.n_vectors

    def forward(self, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if u.ndim < 2 or u.shape[-2] != len(self.S) or u.shape[-1] != self.in_features:
            raise ValueError(
                f"FrameDecoder: expected input (..., {len(self.S)}, {self.in_features}), got {tuple(u.shape)}"
            )
        scalars = u[..., : self.n_scalars].mean(-2)
        local = u[..., self.n_scalars :].unflatten(-1, (self.n_vectors, 3))  # (..., |S|, n_v, 3)
        vectors = torch.einsum("sij,...svj->...vi", self.S, local) / len(self.S)
        return scalars, vectors
