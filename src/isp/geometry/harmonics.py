"""Real spherical harmonics and Wigner-D matrices (e3nn 0.6 basis), batched and fast.

Conventions (those of e3nn 0.6, which every module of the project shares):

* real spherical harmonics of degree l are indexed m = -l..l; the l = 1 block is (x, y, z) and
  ``wigner_D(R, 1) == R``;
* ``spherical_harmonics(R p) == wigner_D_blocks(R) @ spherical_harmonics(p)`` and
  ``wigner_D(R1 @ R2, l) == wigner_D(R1, l) @ wigner_D(R2, l)``;
* a signal on SO(3) with Fourier coefficients F = (F^0, ..., F^lmax), F^l a (2l+1, 2l+1) block,
  is ``f(g) = sum_l sqrt(2l+1) <F^l, D^l(g)>_F``; the functions ``sqrt(2l+1) D^l_ij`` are
  orthonormal under the normalised Haar measure. F is stored flat, ``so3_dim(lmax)`` long, block
  by block, each block row-major; :func:`flat_wigner` returns the matching evaluation vectors.

Speed: D is built from Euler angles (e3nn's Y-X-Y: ``R = Ry(a) Rx(b) Ry(c)``) through the
factorisation ``D(a, b, c) = Dy(a) J Dy(b) J^T Dy(c)``, where ``Dy(t) = sum_k trig_k(t) M_k`` with
``trig = (1, cos t, .., cos lt, sin t, .., sin lt)``, fixed matrices ``M_k`` and ``J = D(Rz(-pi/2))``
(which takes the y axis to the x axis). The fixed matrices are computed once per (l, dtype, device)
from e3nn's generators and cached; no ``matrix_exp`` runs per call. Euler angles are taken with
``atan2`` throughout (also for b), so the result is accurate to rounding even at gimbal lock.
Gradients with respect to R are not supported at gimbal lock (R only ever comes from data).
"""

from __future__ import annotations

import functools
import math

import torch
from e3nn import o3

__all__ = [
    "sh_dim",
    "so3_dim",
    "so3_block_slices",
    "spherical_harmonics",
    "matrix_to_euler_yxy",
    "wigner_D",
    "wigner_D_list",
    "wigner_D_blocks",
    "flat_wigner",
    "rotate_sphere_coefficients",
    "rotate_so3_coefficients",
]


def sh_dim(lmax: int) -> int:
    """Number of real spherical harmonics of degree <= lmax: (lmax + 1)^2."""
    return (lmax + 1) ** 2


def so3_dim(lmax: int) -> int:
    """Length of a flat SO(3) Fourier vector: sum_l (2l + 1)^2 (455 at lmax 6)."""
    return sum((2 * l + 1) ** 2 for l in range(lmax + 1))


def so3_block_slices(lmax: int) -> list[slice]:
    """Slice of each degree's (2l+1)^2 entries inside a flat SO(3) Fourier vector."""
    out, start = [], 0
    for l in range(lmax + 1):
        out.append(slice(start, start + (2 * l + 1) ** 2))
        start += (2 * l + 1) ** 2
    return out


def spherical_harmonics(points: torch.Tensor, lmax: int, normalization: str = "component") -> torch.Tensor:
    """(N.., 3) points (normalised internally) -> (N.., (lmax+1)^2) real SH of degrees 0..lmax.

    ``normalization="component"``: sum_m Y^l_m(x)^2 = 2l + 1 on the unit sphere (Y^0 = 1), so that
    (1/4pi) integral Y^l_m Y^l'_m' = delta; ``"integral"``: orthonormal on the sphere (area 4 pi);
    ``"norm"``: sum_m Y^l_m(x)^2 = 1.
    """
    if points.shape[-1] != 3:
        raise ValueError(f"spherical_harmonics: points must have shape (..., 3), got {tuple(points.shape)}")
    return o3.spherical_harmonics(list(range(lmax + 1)), points, normalize=True, normalization=normalization)


def matrix_to_euler_yxy(R: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(..., 3, 3) rotations -> e3nn Euler angles (a, b, c), each (...), with R = Ry(a) Rx(b) Ry(c).

    R e_y = (sin a sin b, cos b, cos a sin b); all three angles come from atan2 (no acos), so
    near b = 0 or pi the composition is still exact to rounding (a is arbitrary there, c absorbs it).
    """
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"matrix_to_euler_yxy: expected (..., 3, 3) matrices, got {tuple(R.shape)}")
    y = R[..., :, 1]
    a = torch.atan2(y[..., 0], y[..., 2])
    b = torch.atan2(torch.sqrt(y[..., 0] ** 2 + y[..., 2] ** 2), y[..., 1])
    # Rest = (Ry(a) Rx(b))^T R = Ry(c); row 0 of Ry(c) is (cos c, 0, sin c).
    ca, sa, cb, sb = torch.cos(a), torch.sin(a), torch.cos(b), torch.sin(b)
    zero = torch.zeros_like(a)
    one = torch.ones_like(a)
    Ry_a = torch.stack([ca, zero, sa, zero, one, zero, -sa, zero, ca], -1).reshape(a.shape + (3, 3))
    Rx_b = torch.stack([one, zero, zero, zero, cb, -sb, zero, sb, cb], -1).reshape(a.shape + (3, 3))
    rest = (Ry_a @ Rx_b).transpose(-1, -2) @ R
    c = torch.atan2(rest[..., 0, 2], rest[..., 0, 0])
    return a, b, c


@functools.cache
def _float64_tables(l: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(M (2l+1 terms, 2l+1, 2l+1), J (2l+1, 2l+1)) in float64 on the CPU, from e3nn's generators."""
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)  # e3nn builds its generators in the default dtype
    try:
        X = o3.so3_generators(l)  # (3, 2l+1, 2l+1): generators about x, y, z
    finally:
        torch.set_default_dtype(previous)
    n = 2 * l + 1
    # Dy(t) = exp(t X_y) is a trigonometric polynomial of degree l in t: fit it exactly on n
    # equispaced angles (the trig design matrix there is invertible, a real DFT).
    t = torch.arange(n, dtype=torch.float64) * (2 * math.pi / n)
    T = _trig(t, l)  # (n, n)
    Dy = torch.matrix_exp(t[:, None, None] * X[1])  # (n, d, d)
    M = torch.linalg.solve(T, Dy.reshape(n, -1)).reshape(n, n, n)
    J = torch.matrix_exp(-math.pi / 2 * X[2])
    return M, J


def _trig(t: torch.Tensor, l: int) -> torch.Tensor:
    """(...,) angles -> (..., 2l+1) = (1, cos t, .., cos l t, sin t, .., sin l t)."""
    m = torch.arange(1, l + 1, dtype=t.dtype, device=t.device)
    mt = t[..., None] * m
    return torch.cat([torch.ones_like(t)[..., None], torch.cos(mt), torch.sin(mt)], -1)


@functools.cache
def _tables(l: int, dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    M, J = _float64_tables(l)
    return M.to(dtype=dtype, device=device), J.to(dtype=dtype, device=device)


def _dy(t: torch.Tensor, l: int, M: torch.Tensor) -> torch.Tensor:
    return torch.einsum("...k,kij->...ij", _trig(t, l), M)


def _check_rotations(R: torch.Tensor, what: str) -> None:
    if R.ndim < 2 or R.shape[-2:] != (3, 3):
        raise ValueError(f"{what}: expected (..., 3, 3) rotation matrices, got {tuple(R.shape)}")
    if not R.is_floating_point():
        raise ValueError(f"{what}: expected floating-point rotation matrices, got {R.dtype}")


def _wigner_from_angles(a: torch.Tensor, b: torch.Tensor, c: torch.Tensor, l: int) -> torch.Tensor:
    if l == 0:
        return torch.ones(a.shape + (1, 1), dtype=a.dtype, device=a.device)
    M, J = _tables(l, a.dtype, a.device)
    return _dy(a, l, M) @ J @ _dy(b, l, M) @ J.transpose(-1, -2) @ _dy(c, l, M)


def wigner_D(R: torch.Tensor, l: int) -> torch.Tensor:
    """(..., 3, 3) rotations -> (..., 2l+1, 2l+1) real Wigner-D of degree l (D^1(R) = R)."""
    _check_rotations(R, "wigner_D")
    return _wigner_from_angles(*matrix_to_euler_yxy(R), l)


def wigner_D_list(R: torch.Tensor, lmax: int) -> list[torch.Tensor]:
    """(..., 3, 3) -> [D^0, ..., D^lmax], each (..., 2l+1, 2l+1); the Euler angles are computed once."""
    _check_rotations(R, "wigner_D_list")
    a, b, c = matrix_to_euler_yxy(R)
    return [_wigner_from_angles(a, b, c, l) for l in range(lmax + 1)]


def wigner_D_blocks(R: torch.Tensor, lmax: int) -> torch.Tensor:
    """(..., 3, 3) -> (..., (lmax+1)^2, (lmax+1)^2) block-diagonal D^0 (+) ... (+) D^lmax."""
    return _block_diag(wigner_D_list(R, lmax))


def _block_diag(blocks: list[torch.Tensor]) -> torch.Tensor:
    batch = blocks[0].shape[:-2]
    n = sum(b.shape[-1] for b in blocks)
    out = blocks[0].new_zeros(batch + (n, n))
    start = 0
    for b in blocks:
        d = b.shape[-1]
        out[..., start : start + d, start : start + d] = b
        start += d
    return out


def flat_wigner(R: torch.Tensor, lmax: int) -> torch.Tensor:
    """(..., 3, 3) -> (..., so3_dim(lmax)): entries sqrt(2l+1) D^l_ij(R), blocks row-major.

    For a flat Fourier vector F, ``f(R) = (F * flat_wigner(R, lmax)).sum(-1)``.
    """
    blocks = wigner_D_list(R, lmax)
    return torch.cat([math.sqrt(2 * l + 1) * D.flatten(-2) for l, D in enumerate(blocks)], -1)


def rotate_sphere_coefficients(c: torch.Tensor, R: torch.Tensor, lmax: int) -> torch.Tensor:
    """(..., (lmax+1)^2) SH coefficients, one rotation R (3, 3) -> ``D(R) c`` (the signal f(R^-1 x))."""
    return c @ wigner_D_blocks(R.to(c), lmax).transpose(-1, -2)


def rotate_so3_coefficients(F: torch.Tensor, R: torch.Tensor, lmax: int) -> torch.Tensor:
    """(..., so3_dim(lmax)) flat SO(3) coefficients, one rotation R (3, 3) -> ``D^l(R) F^l`` per block
    (the signal f(R^-1 g), left translation)."""
    blocks = []
    for l, (s, D) in enumerate(zip(so3_block_slices(lmax), wigner_D_list(R.to(F), lmax))):
        d = 2 * l + 1
        blocks.append((D @ F[..., s].unflatten(-1, (d, d))).flatten(-2))
    return torch.cat(blocks, -1)
