"""HEALPix point sets on the sphere (grid building only; healpy's RING ordering).

* :func:`healpix_sphere` - all ``12 nside^2`` pixel centres (nside 2 = recursion level 1 = 48 points
  is the S2-convolution kernel grid).
* :func:`healpix_hemisphere` - the pixel centres with ``z >= 0`` about the camera's optical axis +z
  (nside 8 = recursion level 3 gives the 400 points of the paper: 368 with ``z > 0`` plus the 32 on
  the equator ring ``z = 0``, which the published code includes, polar angle <= 90 degrees).
* :func:`quarter_turn_permutation` - the permutation that the rotation ``Rz(+90 deg)`` induces on a
  point set that it maps onto itself. Every HEALPix ring holds a multiple of 4 points spaced evenly
  in azimuth, so both grids above are closed under quarter turns about z (exactly, up to ~1e-15).

Points are ``torch.float64`` unit vectors ``(N, 3)`` in ``(x, y, z)`` order.
"""

from __future__ import annotations

import healpy
import numpy as np
import torch

_TOLERANCE = 1e-9


def _check_nside(nside: int) -> None:
    if not isinstance(nside, int) or nside < 1 or nside & (nside - 1):
        raise ValueError(f"nside must be a positive power of 2, got {nside!r}")


def healpix_sphere(nside: int) -> torch.Tensor:
    """All HEALPix pixel centres: ``(12 nside^2, 3)`` float64 unit vectors, RING order."""
    _check_nside(nside)
    x, y, z = healpy.pix2vec(nside, np.arange(healpy.nside2npix(nside)))
    points = torch.from_numpy(np.stack([x, y, z], -1).astype(np.float64))
    return points / torch.linalg.norm(points, dim=-1, keepdim=True)


def healpix_hemisphere(nside: int) -> torch.Tensor:
    """HEALPix pixel centres with ``z >= 0`` (the equator ring included): ``(P, 3)`` float64.

    ``P = 2 nside^2 + 2 nside`` (nside 8: 400 points). RING order, so the rows run from the
    pole (+z, the optical axis) down to the equator.
    """
    points = healpix_sphere(nside)
    return points[points[:, 2] > -_TOLERANCE]


def quarter_turn_permutation(points: torch.Tensor) -> torch.Tensor:
    """``perm`` (N,) int64 with ``Rz(+90 deg) @ points[i] == points[perm[i]]``.

    ``Rz(+90 deg)`` maps ``(x, y, z) -> (-y, x, z)`` (counter-clockwise seen from +z). For a
    signal ``f`` (..., N) on the points, the rotated signal ``(Rz f)(p) = f(Rz^-1 p)`` is
    ``out[..., perm] = f``, i.e. ``out = f[..., argsort(perm)]``.

    Raises:
        ValueError: the point set is not mapped onto itself by the quarter turn.
    """
    if points.ndim != 2 or points.shape[-1] != 3:
        raise ValueError(f"quarter_turn_permutation: expected points (N, 3), got {tuple(points.shape)}")
    turned = torch.stack([-points[:, 1], points[:, 0], points[:, 2]], -1)
    distance = (turned[:, None, :] - points[None, :, :]).norm(dim=-1)  # exact, unlike cdist's matmul path
    nearest = distance.argmin(-1)
    error = distance.gather(1, nearest[:, None]).max().item()
    if error > _TOLERANCE:
        raise ValueError(f"point set is not closed under a quarter turn about z (worst mismatch {error:.2e})")
    if not torch.equal(torch.sort(nearest).values, torch.arange(len(points))):
        raise ValueError("quarter turn about z does not permute the point set (two points map to one)")
    return nearest


__all__ = ["healpix_sphere", "healpix_hemisphere", "quarter_turn_permutation"]
