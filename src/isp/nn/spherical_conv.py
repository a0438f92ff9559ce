"""Spherical convolutions S2 -> SO(3) and SO(3) -> SO(3), and the SO(3) pointwise nonlinearity.

Signals live in Fourier space (see :mod:`isp.geometry.harmonics`): a sphere signal with C
channels is ``(..., C, (lmax+1)^2)`` real-SH coefficients c (component normalisation,
``f(x) = sum c_lm Y_lm(x)``); an SO(3) signal is ``(..., C, so3_dim(lmax))`` flat blocks F^l
(``f(g) = sum_l sqrt(2l+1) <F^l, D^l(g)>``). A rotation h acts by ``c_l -> D^l(h) c_l`` and
``F^l -> D^l(h) F^l`` (left multiplication: ``f -> f(h^-1 .)``), so every map below that only
multiplies F^l from the right or mixes channels is exactly SO(3)-equivariant.

* :class:`S2Conv`: ``f_out(g) = (1/4pi) int k(g^-1 x) f(x) dx`` -> ``F^l = c_l w_l^T / sqrt(2l+1)``,
  the kernel k given by learned values on a full-sphere HEALPix grid (48 points).
* :class:`SO3Conv`: ``f_out(g) = int k(g^-1 h) f(h) dh`` -> ``F^l K^l^T / sqrt(2l+1)``, the kernel a
  learned weighted sum of point masses on a grid near the identity (168 points).
* :class:`SO3Activation`: evaluate on an SO(3) grid, apply ReLU/SiLU pointwise, fit lmax coefficients
  back with the pseudo-inverse. On a grid that is a union of H-orbits (:func:`so3_orbit_grid`) this
  is exactly H-equivariant: left multiplication by h permutes the grid, the nonlinearity commutes
  with the permutation and ``pinv(P W) = pinv(W) P^T``.

Initialisation: kernel values ~ N(0, 1) scaled by 1/sqrt(P * C_in), which keeps the signal power
(``mean_g f(g)^2 = |F|^2``) about constant through a convolution.

Constants (harmonics, Wigner matrices, grid matrices) are built in float64 and kept as float64
sources; :class:`ExactConstants` re-derives the buffers from them on every dtype/device change,
so ``float -> double`` gives exact float64 constants (the exact-equivariance tests need them).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import torch
from torch import nn

from isp.geometry.grids import healpix_sphere
from isp.geometry.groups import gram_is_full_rank
from isp.geometry.harmonics import flat_wigner, sh_dim, so3_block_slices, so3_dim, spherical_harmonics, wigner_D_list

__all__ = [
    "ExactConstants",
    "S2Conv",
    "SO3Conv",
    "SO3Activation",
    "so3_local_grid",
    "activation_function",
]

ACTIVATIONS: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
    "relu": torch.relu,
    "silu": torch.nn.functional.silu,
}


def activation_function(name: str) -> Callable[[torch.Tensor], torch.Tensor]:
    if name not in ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}: expected one of {', '.join(ACTIVATIONS)}")
    return ACTIVATIONS[name]


class ExactConstants(nn.Module):
    """Base for modules with fixed float64-derived buffers (non-persistent, not in checkpoints).

    ``self.register_constant(name, value)`` stores a float64 source and a buffer; after any
    ``.to()/.double()/.float()/.cuda()`` the buffer is recast from the source (one rounding).
    """

    def __init__(self) -> None:
        super().__init__()
        self._constant_sources: dict[str, torch.Tensor] = {}

    def register_constant(self, name: str, value: torch.Tensor) -> None:
        source = value.detach().to(device="cpu", dtype=torch.float64).contiguous()
        self._constant_sources[name] = source
        self.register_buffer(name, source.to(torch.get_default_dtype()), persistent=False)

    def _apply(self, fn, recurse=True):  # type: ignore[override]
        super()._apply(fn, recurse)
        for name, source in self._constant_sources.items():
            current = self._buffers[name]
            self._buffers[name] = source.to(device=current.device, dtype=current.dtype)
        return self


def so3_local_grid(max_beta: float = math.pi / 8, n_alpha: int = 8, n_beta: int = 3, n_gamma: int = 7) -> torch.Tensor:
    """(n_alpha n_beta n_gamma, 3, 3) rotations Ry(a) Rx(b) Ry(c - a): tilts b = max_beta * (1..n_beta)/n_beta
    of the pole in n_alpha directions a, each with n_gamma spins c in [0, 2 pi) (168 at the defaults).

    The kernel support of the SO(3) convolution (as in Image2Sphere): rotations that move the
    e3nn pole (+y) by at most ``max_beta``.
    """
    a = torch.arange(n_alpha, dtype=torch.float64) * (2 * math.pi / n_alpha)
    b = torch.arange(1, n_beta + 1, dtype=torch.float64) * (max_beta / n_beta)
    c = torch.arange(n_gamma, dtype=torch.float64) * (2 * math.pi / n_gamma)
    A, B, C = torch.meshgrid(a, b, c, indexing="ij")
    return _angles_to_matrix(A.flatten(), B.flatten(), C.flatten() - A.flatten())


def _angles_to_matrix(a: torch.Tensor, b: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    def ry(t):
        ct, st, o, z = torch.cos(t), torch.sin(t), torch.ones_like(t), torch.zeros_like(t)
        return torch.stack([ct, z, st, z, o, z, -st, z, ct], -1).reshape(t.shape + (3, 3))

    def rx(t):
        ct, st, o, z = torch.cos(t), torch.sin(t), torch.ones_like(t), torch.zeros_like(t)
        return torch.stack([o, z, z, z, ct, -st, z, st, ct], -1).reshape(t.shape + (3, 3))

    return ry(a) @ rx(b) @ ry(c)


def _check_last(x: torch.Tensor, size: int, channels: int, what: str) -> None:
    if x.ndim < 2 or x.shape[-1] != size or x.shape[-2] != channels:
        raise ValueError(f"{what}: expected input (..., {channels}, {size}), got {tuple(x.shape)}")


def _kernel_wigner(grid: torch.Tensor, lmax: int) -> torch.Tensor:
    """(P, 3, 3) -> (P, so3_dim) plain (unscaled) flat D^l blocks."""
    return torch.cat([d.flatten(-2) for d in wigner_D_list(grid.to(torch.float64), lmax)], -1)


@functools.cache
def _local_kernel_wigner(lmax: int) -> torch.Tensor:
    return _kernel_wigner(so3_local_grid(), lmax)


@functools.lru_cache(maxsize=32)
def _grid_evaluation(grid_bytes: bytes, lmax: int) -> torch.Tensor:
    """(so3_dim(lmax), N) float64: coefficients -> values on the grid; cached per grid, since every
    activation of a policy shares one grid."""
    grid = torch.frombuffer(bytearray(grid_bytes), dtype=torch.float64).reshape(-1, 3, 3)
    return flat_wigner(grid, lmax).T.contiguous()


@functools.lru_cache(maxsize=32)
def _grid_fit(grid_bytes: bytes, lmax: int) -> torch.Tensor:
    """(N, so3_dim(lmax)) float64 least-squares fit, pinv(W)^T = W (W^T W)^-1 (W = flat Wigner of the grid)."""
    Wt = _grid_evaluation(grid_bytes, lmax)  # (d, N)
    if not gram_is_full_rank(Wt.T):
        raise ValueError(f"SO3Activation: grid of {Wt.shape[1]} rotations has rank < {len(Wt)} at lmax {lmax}")
    return torch.linalg.solve(Wt @ Wt.T, Wt).T.contiguous()


class _KernelConv(ExactConstants):
    """Shared part of the two convolutions: ``kernel()`` from ``weight`` and a fixed basis, cached
    in eval mode under ``torch.no_grad()`` (keyed on the weight's version, dtype and device), so
    repeated denoising steps do not rebuild it."""

    weight: nn.Parameter

    def build_kernel(self) -> torch.Tensor:
        raise NotImplementedError

    def kernel(self) -> torch.Tensor:
        return self._cached("kernel", self.build_kernel)

    def _cached(self, name: str, build: Callable[[], torch.Tensor], *key: object) -> torch.Tensor:
        """``build()``, rebuilt while training or with gradients on, else kept until the weight
        (or ``key``) changes."""
        caches = self.__dict__.setdefault("_kernel_caches", {})
        if self.training or torch.is_grad_enabled():
            caches.pop(name, None)
            return build()
        full_key = (self.weight._version, self.weight.data_ptr(), self.weight.dtype, self.weight.device, *key)
        cache = caches.get(name)
        if cache is None or cache[0] != full_key:
            cache = caches[name] = (full_key, build())
        return cache[1]

    def _apply(self, fn, recurse=True):  # type: ignore[override]
        self.__dict__.pop("_kernel_caches", None)
        return super()._apply(fn, recurse)


class S2Conv(_KernelConv):
    """Sphere (..., C_in, (lmax+1)^2) -> SO(3) (..., C_out, so3_dim(lmax)).

    ``F^l[o]_{mn} = sum_i c^l[i]_m psi^l[i, o]_n / sqrt(2l+1)``, ``psi[i, o] = sum_p v[i, o, p] Y(x_p) / sqrt(P C_in)``.
    """

    def __init__(self, in_channels: int, out_channels: int, lmax: int, kernel_points: torch.Tensor | None = None):
        super().__init__()
        points = healpix_sphere(2) if kernel_points is None else kernel_points
        self.in_channels, self.out_channels, self.lmax = in_channels, out_channels, lmax
        self.weight = nn.Parameter(torch.randn(in_channels, out_channels, len(points)))
        self.register_constant("Y", spherical_harmonics(points.to(torch.float64), lmax))  # (P, sh)
        self._norm = 1.0 / math.sqrt(len(points) * in_channels)

    def build_kernel(self) -> torch.Tensor:
        """(C_in, C_out, (lmax+1)^2) harmonic coefficients of the learned kernels."""
        return torch.einsum("pk,iop->iok", self.Y, self.weight) * self._norm

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _check_last(x, sh_dim(self.lmax), self.in_channels, "S2Conv")
        psi = self.kernel()
        blocks = []
        for l in range(self.lmax + 1):
            s = slice(l * l, (l + 1) ** 2)
            out = torch.einsum("...im,ion->...omn", x[..., s], psi[..., s]) * (1.0 / math.sqrt(2 * l + 1))
            blocks.append(out.flatten(-2))
        return torch.cat(blocks, -1)

    def extra_repr(self) -> str:
        return f"{self.in_channels}, {self.out_channels}, lmax={self.lmax}, kernel_points={self.weight.shape[-1]}"


class SO3Conv(_KernelConv):
    """SO(3) (..., C_in, so3_dim(lmax)) -> SO(3) (..., C_out, so3_dim(lmax)).

    ``F_out^l[o] = sum_i F^l[i] psi^l[i, o]^T``, ``psi^l[i, o] = sum_p v[i, o, p] D^l(g_p) / sqrt(P C_in)``
    for kernel points g_p (default :func:`so3_local_grid`, 168 rotations near the identity).
    """

    def __init__(self, in_channels: int, out_channels: int, lmax: int, kernel_grid: torch.Tensor | None = None):
        super().__init__()
        self.in_channels, self.out_channels, self.lmax = in_channels, out_channels, lmax
        D = _local_kernel_wigner(lmax) if kernel_grid is None else _kernel_wigner(kernel_grid, lmax)  # (P, so3_dim)
        self.weight = nn.Parameter(torch.randn(in_channels, out_channels, len(D)))
        self.register_constant("D", D)
        self._slices = so3_block_slices(lmax)
        self._norm = 1.0 / math.sqrt(len(D) * in_channels)

    def build_kernel(self) -> torch.Tensor:
        """(C_in, C_out, so3_dim) flat blocks psi^l (each (2l+1, 2l+1) row-major)."""
        return torch.einsum("pk,iop->iok", self.D, self.weight) * self._norm

    def sample_kernel(self, wigner: torch.Tensor) -> torch.Tensor:
        """The convolution followed by evaluation on the elements of S, as one (C_in so3_dim, |S| C_out)
        matrix: ``G[(i, l m k), (s, o)] = sum_n psi^l[i, o]_{n k} W[(l m n), s]`` for the sampling matrix
        ``W`` (so3_dim, |S|) of :class:`~isp.nn.group_sampling.GroupSampler`, so that
        ``sum_(i, lmk) F[i, lmk] G[(i, lmk), (s, o)] = sum_(lmn) F_out^l[o]_{mn} W[(l m n), s]``."""
        psi = self.kernel()
        blocks = []
        for l, s in enumerate(self._slices):
            d = 2 * l + 1
            K = psi[..., s].unflatten(-1, (d, d))  # (C_in, C_out, n, k)
            W = wigner[s].unflatten(0, (d, d))  # (m, n, |S|)
            blocks.append(torch.einsum("ionk,mns->imkso", K, W).flatten(1, 2))  # (C_in, d d, |S|, C_out)
        return torch.cat(blocks, 1).flatten(0, 1).flatten(1)

    def sampled(self, x: torch.Tensor, wigner: torch.Tensor) -> torch.Tensor:
        """``GroupSampler(S)(self(x))``: (..., C_in, so3_dim) -> (..., |S|, C_out) in one matrix product with
        :meth:`sample_kernel` (kept between calls in eval mode without gradients). For many inputs and
        few output channels per element, as the noisy action's embedding, this is cheaper than the
        per-degree products of ``forward`` and the sampling after them."""
        _check_last(x, so3_dim(self.lmax), self.in_channels, "SO3Conv")
        if wigner.shape[0] != so3_dim(self.lmax):
            raise ValueError(
                f"SO3Conv.sampled: expected a sampling matrix ({so3_dim(self.lmax)}, |S|), got {tuple(wigner.shape)}"
            )
        G = self._cached("sampled", lambda: self.sample_kernel(wigner), wigner.data_ptr(), wigner._version)
        return (x.flatten(-2) @ G).unflatten(-1, (wigner.shape[1], self.out_channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _check_last(x, so3_dim(self.lmax), self.in_channels, "SO3Conv")
        psi = self.kernel()
        blocks = []
        for l, s in enumerate(self._slices):
            d = 2 * l + 1
            F = x[..., s].unflatten(-1, (d, d))  # (..., C_in, m, k)
            K = psi[..., s].unflatten(-1, (d, d))  # (C_in, C_out, n, k)
            blocks.append(torch.einsum("...imk,ionk->...omn", F, K).flatten(-2))
        return torch.cat(blocks, -1)

    def extra_repr(self) -> str:
        return f"{self.in_channels}, {self.out_channels}, lmax={self.lmax}, kernel_points={self.weight.shape[-1]}"


class SO3Activation(ExactConstants):
    """Pointwise nonlinearity on SO(3): (..., C, so3_dim(lmax_in)) -> (..., C, so3_dim(lmax_out)).

    ``F_out = pinv(W_out) act(W_in F)``, ``W = flat_wigner(grid)``; ``grid`` (N, 3, 3) should be a
    union of H-orbits (exact H-equivariance) with ``W_out`` of full column rank (checked).
    """

    def __init__(self, lmax_in: int, lmax_out: int, grid: torch.Tensor, activation: str = "relu"):
        super().__init__()
        self.lmax_in, self.lmax_out, self.activation = lmax_in, lmax_out, activation
        self._act = activation_function(activation)
        grid = grid.to(device="cpu", dtype=torch.float64).contiguous()
        key = grid.numpy().tobytes()
        self.register_constant("from_grid", _grid_fit(key, lmax_out))  # (N, d_out), checks the rank
        self.register_constant("to_grid", _grid_evaluation(key, lmax_in))  # (d_in, N)
        self.n_points = len(grid)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-1] != so3_dim(self.lmax_in):
            raise ValueError(f"SO3Activation: expected input (..., C, {so3_dim(self.lmax_in)}), got {tuple(x.shape)}")
        return self._act(x @ self.to_grid) @ self.from_grid

    def extra_repr(self) -> str:
        return f"lmax {self.lmax_in} -> {self.lmax_out}, {self.n_points} grid points, {self.activation}"
