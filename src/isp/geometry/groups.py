"""Finite rotation groups H, sampling sets S = H * offsets, and SO(3) grids made of H-orbits.

* :func:`icosahedral_group` - I60, the 60 rotations of the icosahedron (scipy's ``'I'`` group);
* :func:`cyclic_group_z` - C_N, the N rotations by multiples of 2 pi / N about the world z axis;
* :func:`symmetry_group` - either of them by name (``"I60"``, ``"C8"``, ``"C<N>"``);
* :func:`orbit_set` - ``S = {h s_k : h in H, k}``, closed under left multiplication by H;
* :func:`left_action_permutation` - the permutation of S that left multiplication by each h induces;
* :func:`spread_offsets` - offsets whose H-orbits cover SO(3) evenly (greedy farthest orbit);
* :func:`so3_orbit_grid` - a union of H-orbits on which the flat Wigner matrix up to ``lmax`` has
  full column rank (the grid of the SO(3) pointwise activation).

Ordering convention: ``S[k * |H| + i] = H[i] @ offsets[k]`` (offset-major), and ``H[0]`` is the
identity. Everything is float64 ``(n, 3, 3)``; matrices act on column vectors.
"""

from __future__ import annotations

import math
import re

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from isp.geometry.harmonics import flat_wigner, so3_dim
from isp.geometry.rotations import quat_to_matrix, rotation_about_z

_MATCH_TOLERANCE = 1e-8

__all__ = [
    "icosahedral_group",
    "cyclic_group_z",
    "symmetry_group",
    "rotation_angle",
    "orbit_set",
    "left_action_permutation",
    "spread_offsets",
    "so3_orbit_grid",
    "gram_is_full_rank",
]


def rotation_angle(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (...,) rotation angle in [0, pi], from atan2(|axis part|, trace part)."""
    skew = torch.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    trace = R.diagonal(dim1=-2, dim2=-1).sum(-1)
    return torch.atan2(torch.linalg.norm(skew, dim=-1), trace - 1)


def _identity_first(R: torch.Tensor) -> torch.Tensor:
    """Stable sort by rotation angle (identity first), ties kept in the input order."""
    angle = rotation_angle(R)
    order = np.argsort(np.round(angle.numpy(), 9), kind="stable")
    return R[torch.from_numpy(order)]


def icosahedral_group(dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """(60, 3, 3): the icosahedral rotation group I60 (scipy's ``Rotation.create_group('I')``).

    Sorted by rotation angle, identity first. Classes: 1 identity, 12 by 72 deg, 12 by 144 deg,
    20 by 120 deg, 15 by 180 deg.
    """
    R = torch.from_numpy(Rotation.create_group("I").as_matrix()).to(torch.float64)
    return _identity_first(R).to(dtype)


def cyclic_group_z(n: int, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """(n, 3, 3): rotations by 2 pi k / n about the world z axis, k = 0..n-1."""
    if n < 1:
        raise ValueError(f"cyclic group order must be >= 1, got {n}")
    return rotation_about_z(torch.arange(n, dtype=torch.float64) * (2 * math.pi / n)).to(dtype)


def symmetry_group(name: str, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """A group by name: ``"I60"`` (icosahedral) or ``"C<N>"`` (cyclic about world z, e.g. ``"C8"``)."""
    if name == "I60":
        return icosahedral_group(dtype)
    match = re.fullmatch(r"C(\d+)", name)
    if match:
        return cyclic_group_z(int(match.group(1)), dtype)
    raise ValueError(f"unknown symmetry group {name!r}: expected 'I60' or 'C<N>' (e.g. 'C8')")


def orbit_set(H: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """H (|H|, 3, 3), offsets (K, 3, 3) -> S (K |H|, 3, 3) with ``S[k |H| + i] = H[i] @ offsets[k]``."""
    if H.ndim != 3 or offsets.ndim != 3 or H.shape[1:] != (3, 3) or offsets.shape[1:] != (3, 3):
        raise ValueError(
            f"orbit_set: expected H (n, 3, 3) and offsets (k, 3, 3), got {tuple(H.shape)} and {tuple(offsets.shape)}"
        )
    return (H[None] @ offsets[:, None]).reshape(-1, 3, 3)


def left_action_permutation(H: torch.Tensor, S: torch.Tensor) -> torch.Tensor:
    """perm (|H|, |S|) int64 with ``H[a] @ S[i] == S[perm[a, i]]``.

    Raises:
        ValueError: S is not closed under left multiplication by H, or has repeated elements.
    """
    flat = S.flatten(-2)  # (|S|, 9); trace(A^T B) = 3 exactly when A == B, smaller otherwise
    rows = []
    for h in H:
        moved = (h @ S).flatten(-2)
        index = (moved @ flat.T).argmax(-1)
        worst = (moved - flat[index]).abs().max().item()
        if worst > _MATCH_TOLERANCE:
            raise ValueError(
                f"set of {len(S)} rotations is not closed under the group of order {len(H)} (worst mismatch {worst:.2e})"
            )
        if not torch.equal(torch.sort(index).values, torch.arange(len(S))):
            raise ValueError("set of rotations has repeated elements (left multiplication is not a permutation)")
        rows.append(index)
    perm = torch.stack(rows)
    return perm


def spread_offsets(
    H: torch.Tensor, n: int, seed: int = 0, n_candidates: int = 4096, include_identity: bool = True
) -> torch.Tensor:
    """(n, 3, 3) offsets whose H-orbits lie far apart: greedy farthest-orbit selection.

    Left multiplication by H is an isometry of SO(3), so the points of one orbit are always
    separated by the smallest rotation angle of H; a new offset is the (seeded, Haar-random)
    candidate whose distance to the nearest point of the orbits chosen so far is largest.
    Candidates come from numpy's ``RandomState(seed)`` (a stream that never changes). The
    first offset is the identity when ``include_identity`` (then the orbit set starts with H).
    """
    if n < 1:
        raise ValueError(f"spread_offsets: need n >= 1 offsets, got {n}")
    # numpy's legacy RandomState stream is frozen by NumPy's compatibility policy, so the grid (a
    # fixed constant that checkpoints do not store) is the same on every machine and version
    quats = torch.from_numpy(np.random.RandomState(seed).standard_normal((n_candidates, 4)))
    candidates = quat_to_matrix(quats)
    chosen = [torch.eye(3, dtype=torch.float64) if include_identity else candidates[0]]
    # closeness = trace(c^T p) = 1 + 2 cos(angle): larger is closer; keep each candidate's max.
    flat_c = candidates.flatten(-2)
    closest = torch.full((n_candidates,), -math.inf, dtype=torch.float64)
    while len(chosen) < n:
        orbit = (H @ chosen[-1]).flatten(-2)
        closest = torch.maximum(closest, (flat_c @ orbit.T).amax(-1))
        chosen.append(candidates[int(closest.argmin())])
    return torch.stack(chosen)


def gram_is_full_rank(W: torch.Tensor, tolerance: float = 1e-10) -> bool:
    """Whether (N, d) W has full column rank d: the Cholesky pivots of W^T W (whose product is the
    determinant, so one vanishes on a rank drop) all exceed ``tolerance`` times the largest.
    (Cheaper and steadier on a loaded CPU than an SVD or a symmetric eigensolver.)"""
    L, info = torch.linalg.cholesky_ex(W.T @ W)
    if int(info) != 0:
        return False
    pivots = L.diagonal() ** 2
    return bool(pivots.min() > tolerance * pivots.max())


def so3_orbit_grid(H: torch.Tensor, n_points: int, lmax: int, seed: int = 0) -> torch.Tensor:
    """(K |H|, 3, 3) union of K = ceil(n_points / |H|) spread H-orbits (the identity orbit first).

    Raises:
        ValueError: the flat Wigner matrix of the grid up to ``lmax`` does not have full column
            rank ``so3_dim(lmax)`` (ask for more points).
    """
    K = max(1, math.ceil(n_points / len(H)))
    grid = orbit_set(H, spread_offsets(H, K, seed=seed))
    need = so3_dim(lmax)
    if len(grid) < need:
        raise ValueError(f"SO(3) grid of {len(grid)} points cannot resolve lmax {lmax} ({need} coefficients)")
    if not gram_is_full_rank(flat_wigner(grid, lmax)):
        raise ValueError(f"SO(3) grid of {len(grid)} points ({K} orbits of {len(H)}) has rank < {need} at lmax {lmax}")
    return grid
