"""Rotation conversions, batched over leading dimensions.

Conventions used everywhere in the project:

* quaternions are scalar-last ``(x, y, z, w)`` (robosuite's order), returned with ``w >= 0``;
* matrices act on column vectors, ``v_world = R @ v_body``;
* the 6-D representation is the first two COLUMNS of ``R``, ``[R[:, 0], R[:, 1]]`` (the gripper x
  and y axes in the world frame); under a world rotation ``g`` both columns transform as vectors;
* rotation vectors are ``axis * angle`` with ``angle`` in ``[0, pi]``.

Every function takes a ``torch.Tensor`` or a ``numpy.ndarray`` and returns the same kind.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TypeVar

import numpy as np
import torch

Array = TypeVar("Array", torch.Tensor, np.ndarray)


def _accepts_numpy(fn: Callable[..., torch.Tensor]) -> Callable[..., Array]:
    """Run a torch implementation on numpy input and hand back numpy output."""

    @functools.wraps(fn)
    def wrapper(x, *args, **kwargs):
        if isinstance(x, np.ndarray):
            return fn(torch.from_numpy(np.asarray(x)), *args, **kwargs).numpy()
        return fn(x, *args, **kwargs)

    return wrapper


def _check_last_dims(x: torch.Tensor, shape: tuple[int, ...], what: str) -> None:
    if tuple(x.shape[x.ndim - len(shape) :]) != shape or x.ndim < len(shape):
        raise ValueError(f"{what}: expected shape (..., {', '.join(map(str, shape))}), got {tuple(x.shape)}")


@_accepts_numpy
def quat_to_matrix(quat: torch.Tensor) -> torch.Tensor:
    """(..., 4) xyzw quaternion -> (..., 3, 3) rotation matrix (the quaternion is normalised first)."""
    _check_last_dims(quat, (4,), "quat_to_matrix")
    q = quat / torch.linalg.norm(quat, dim=-1, keepdim=True)
    x, y, z, w = q.unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z),
        2 * (x * y - z * w),
        2 * (x * z + y * w),
        2 * (x * y + z * w),
        1 - 2 * (x * x + z * z),
        2 * (y * z - x * w),
        2 * (x * z - y * w),
        2 * (y * z + x * w),
        1 - 2 * (x * x + y * y),
    ]
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


@_accepts_numpy
def matrix_to_quat(matrix: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrix -> (..., 4) xyzw unit quaternion with w >= 0.

    Shepperd's method: the largest of the four squared components sets the branch, so the
    division is never by a small number.
    """
    _check_last_dims(matrix, (3, 3), "matrix_to_quat")
    m = matrix
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # 4 * component^2 for (w, x, y, z)
    sq = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    r = torch.sqrt(sq.clamp_min(0.0))
    # candidate quaternions (w, x, y, z), each scaled by 4 * (its pivot component)
    c0 = torch.stack(
        [sq[..., 0], m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1
    )
    c1 = torch.stack(
        [m[..., 2, 1] - m[..., 1, 2], sq[..., 1], m[..., 1, 0] + m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0]], -1
    )
    c2 = torch.stack(
        [m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] + m[..., 0, 1], sq[..., 2], m[..., 2, 1] + m[..., 1, 2]], -1
    )
    c3 = torch.stack(
        [m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 2, 1] + m[..., 1, 2], sq[..., 3]], -1
    )
    candidates = torch.stack([c0, c1, c2, c3], -2) / (2 * r.clamp_min(1e-12))[..., None]
    best = sq.argmax(-1)
    wxyz = torch.take_along_dim(candidates, best[..., None, None].expand(*best.shape, 1, 4), dim=-2).squeeze(-2)
    wxyz = wxyz / torch.linalg.norm(wxyz, dim=-1, keepdim=True)
    wxyz = torch.where(wxyz[..., :1] < 0, -wxyz, wxyz)
    return torch.cat([wxyz[..., 1:], wxyz[..., :1]], -1)


@_accepts_numpy
def matrix_to_rot6d(matrix: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 6) = [R[:, 0], R[:, 1]], the first two columns."""
    _check_last_dims(matrix, (3, 3), "matrix_to_rot6d")
    return torch.cat([matrix[..., :, 0], matrix[..., :, 1]], -1)


@_accepts_numpy
def rot6d_to_matrix(rot6d: torch.Tensor) -> torch.Tensor:
    """(..., 6) two columns -> (..., 3, 3) by Gram-Schmidt: b1 = a1/|a1|, b2 = unit(a2 - (b1.a2) b1), b3 = b1 x b2."""
    _check_last_dims(rot6d, (6,), "rot6d_to_matrix")
    a1, a2 = rot6d[..., :3], rot6d[..., 3:]
    b1 = a1 / torch.linalg.norm(a1, dim=-1, keepdim=True).clamp_min(1e-12)
    a2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2 / torch.linalg.norm(a2, dim=-1, keepdim=True).clamp_min(1e-12)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


@_accepts_numpy
def rotvec_to_quat(rotvec: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle -> (..., 4) xyzw; q = (sin(t/2) axis, cos(t/2)), with a series near t = 0."""
    _check_last_dims(rotvec, (3,), "rotvec_to_quat")
    angle = torch.linalg.norm(rotvec, dim=-1, keepdim=True)
    small = angle < 1e-4
    safe = torch.where(small, torch.ones_like(angle), angle)
    # sin(t/2)/t = 1/2 - t^2/48 + ...
    scale = torch.where(small, 0.5 - angle**2 / 48.0, torch.sin(safe / 2) / safe)
    quat = torch.cat([rotvec * scale, torch.cos(angle / 2)], -1)
    return torch.where(quat[..., 3:] < 0, -quat, quat)


@_accepts_numpy
def quat_to_rotvec(quat: torch.Tensor) -> torch.Tensor:
    """(..., 4) xyzw -> (..., 3) axis-angle with angle in [0, pi]; t = 2 atan2(|v|, w)."""
    _check_last_dims(quat, (4,), "quat_to_rotvec")
    q = quat / torch.linalg.norm(quat, dim=-1, keepdim=True)
    q = torch.where(q[..., 3:] < 0, -q, q)
    vec, w = q[..., :3], q[..., 3:]
    sin_half = torch.linalg.norm(vec, dim=-1, keepdim=True)
    angle = 2 * torch.atan2(sin_half, w)
    small = sin_half < 1e-6
    # angle / sin(t/2) -> 2 + t^2/12 as t -> 0 (w ~ 1)
    scale = torch.where(small, 2.0 + angle**2 / 12.0, angle / torch.where(small, torch.ones_like(sin_half), sin_half))
    return vec * scale


def rotvec_to_matrix(rotvec: Array) -> Array:
    """(..., 3) axis-angle -> (..., 3, 3)."""
    return quat_to_matrix(rotvec_to_quat(rotvec))


def matrix_to_rotvec(matrix: Array) -> Array:
    """(..., 3, 3) -> (..., 3) axis-angle with angle in [0, pi]."""
    return quat_to_rotvec(matrix_to_quat(matrix))


@_accepts_numpy
def orthonormalize(matrix: torch.Tensor) -> torch.Tensor:
    """Nearest rotation matrix (polar decomposition by SVD, det fixed to +1)."""
    _check_last_dims(matrix, (3, 3), "orthonormalize")
    u, _, vh = torch.linalg.svd(matrix)
    det = torch.linalg.det(u @ vh)
    fix = torch.ones(matrix.shape[:-2] + (3,), dtype=matrix.dtype, device=matrix.device)
    fix[..., 2] = det
    return u @ (fix[..., :, None] * vh)


def rotation_about_z(angle: torch.Tensor | float, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """(...,) angles (radians) -> (..., 3, 3) rotations about the world z axis."""
    angle = torch.as_tensor(angle, dtype=dtype)
    c, s = torch.cos(angle), torch.sin(angle)
    zero, one = torch.zeros_like(angle), torch.ones_like(angle)
    return torch.stack([c, -s, zero, s, c, zero, zero, zero, one], -1).reshape(angle.shape + (3, 3))


def random_rotations(
    n: int, generator: torch.Generator | None = None, dtype: torch.dtype = torch.float64
) -> torch.Tensor:
    """(n, 3, 3) rotations drawn uniformly (Haar) from SO(3), via normalised Gaussian quaternions."""
    quat = torch.randn(n, 4, generator=generator, dtype=dtype)
    return quat_to_matrix(quat)


def geodesic_angle(r1: Array, r2: Array) -> Array:
    """(..., 3, 3) x (..., 3, 3) -> (...,) angle of r1^T r2 in radians."""
    if isinstance(r1, np.ndarray):
        return geodesic_angle(torch.from_numpy(r1), torch.from_numpy(np.asarray(r2))).numpy()
    rel = r1.transpose(-1, -2) @ r2
    cos = ((rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1.0, 1.0)
    return torch.acos(cos)


__all__ = [
    "quat_to_matrix",
    "matrix_to_quat",
    "matrix_to_rot6d",
    "rot6d_to_matrix",
    "rotvec_to_quat",
    "quat_to_rotvec",
    "rotvec_to_matrix",
    "matrix_to_rotvec",
    "orthonormalize",
    "rotation_about_z",
    "random_rotations",
    "geodesic_angle",
]
