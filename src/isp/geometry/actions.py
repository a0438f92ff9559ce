"""The 10-D absolute action layout and how a world rotation acts on observations and actions.

Action (..., 10) = [position (3), R[:, 0] (3), R[:, 1] (3), gripper (1)].
A world rotation g (about a centre c) acts by
    position p -> c + g (p - c),   columns r -> g r,   orientation R -> g R,
and leaves the eye-in-hand image and gripper values unchanged.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from isp.geometry.rotations import (
    matrix_to_quat,
    matrix_to_rot6d,
    matrix_to_rotvec,
    quat_to_matrix,
    rot6d_to_matrix,
    rotvec_to_matrix,
)

ACTION_DIM = 10
POSITION = slice(0, 3)
ROT6D = slice(3, 9)
GRIPPER = slice(9, 10)


def split_action(action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(..., 10) -> position (..., 3), rotation matrix (..., 3, 3) by Gram-Schmidt, gripper (..., 1)."""
    if action.shape[-1] != ACTION_DIM:
        raise ValueError(f"action: expected last dimension {ACTION_DIM}, got shape {tuple(action.shape)}")
    return action[..., POSITION], rot6d_to_matrix(action[..., ROT6D]), action[..., GRIPPER]


def join_action(position: torch.Tensor, rotation: torch.Tensor, gripper: torch.Tensor) -> torch.Tensor:
    """position (..., 3), rotation (..., 3, 3), gripper (..., 1) -> (..., 10)."""
    return torch.cat([position, matrix_to_rot6d(rotation), gripper], -1)


def to_rotvec_action(action: np.ndarray) -> np.ndarray:
    """(..., 10) [pos, R[:,0], R[:,1], gripper] -> (..., 7) [pos, rotation vector, gripper]
    (robosuite's absolute OSC format; the rotation vector is only made at the last moment, since it
    flips by 2 pi near angle pi)."""
    action = np.asarray(action, dtype=np.float64)
    if action.shape[-1] != ACTION_DIM:
        raise ValueError(f"action: expected last dimension {ACTION_DIM}, got shape {action.shape}")
    rotvec = matrix_to_rotvec(rot6d_to_matrix(action[..., ROT6D]))
    return np.concatenate([action[..., POSITION], rotvec, action[..., GRIPPER]], -1)


def from_rotvec_action(action: np.ndarray) -> np.ndarray:
    """(..., 7) [pos, rotation vector, gripper] -> (..., 10) [pos, R[:,0], R[:,1], gripper]."""
    action = np.asarray(action, dtype=np.float64)
    if action.shape[-1] != 7:
        raise ValueError(f"action: expected last dimension 7, got shape {action.shape}")
    rot6d = matrix_to_rot6d(rotvec_to_matrix(action[..., 3:6]))
    return np.concatenate([action[..., :3], rot6d, action[..., 6:]], -1)


def _rotate_points(points: torch.Tensor, g: torch.Tensor, center: torch.Tensor | None) -> torch.Tensor:
    """c + g (p - c) for points (..., 3) and g (3, 3) or broadcastable (..., 3, 3)."""
    if center is None:
        return (g @ points.unsqueeze(-1)).squeeze(-1)
    center = center.to(points)
    return (g @ (points - center).unsqueeze(-1)).squeeze(-1) + center


def rotate_action(action: torch.Tensor, g: torch.Tensor, center: torch.Tensor | None = None) -> torch.Tensor:
    """World rotation g acting on (..., 10) actions; g is (3, 3) or (B, 1, 3, 3)-style broadcastable."""
    g = g.to(action)
    position = _rotate_points(action[..., POSITION], g, center)
    col0 = (g @ action[..., 3:6].unsqueeze(-1)).squeeze(-1)
    col1 = (g @ action[..., 6:9].unsqueeze(-1)).squeeze(-1)
    return torch.cat([position, col0, col1, action[..., GRIPPER]], -1)


def clip_action_norms(action: torch.Tensor, radius: float = math.sqrt(3.0)) -> torch.Tensor:
    """(..., 10) actions with each 3-vector block v (position, R e0, R e1) scaled onto the ball
    |v| <= radius, v -> v min(1, radius / |v|), and the gripper clamped to [-1, 1].

    The rotation-invariant counterpart of a box clamp to [-1, 1]^10: clip(g a) = g clip(a) for every
    rotation g (a box clamp mixes in the axes g turns). At radius sqrt(3) the ball holds the box
    [-1, 1]^3, so a block inside the box is never changed.
    """
    blocks = action[..., :9].unflatten(-1, (3, 3))
    norms = blocks.norm(dim=-1, keepdim=True)
    # blocks inside the ball pass bit for bit (a scale of radius / radius is not exactly 1 in torch)
    scaled = torch.where(norms > radius, blocks * (radius / norms), blocks)
    return torch.cat([scaled.flatten(-2), action[..., GRIPPER].clamp(-1.0, 1.0)], -1)


def rotate_observation(
    obs: dict[str, torch.Tensor], g: torch.Tensor, center: torch.Tensor | None = None
) -> dict[str, torch.Tensor]:
    """World rotation g acting on an observation dict: eef_pos -> c + g (p - c), eef_quat: R -> g R.

    Every other key (image, gripper_qpos, ...) is passed through unchanged.
    """
    out = dict(obs)
    g_pos = g.to(obs["eef_pos"])
    out["eef_pos"] = _rotate_points(obs["eef_pos"], g_pos, center)
    quat = obs["eef_quat"]
    out["eef_quat"] = matrix_to_quat(g.to(quat) @ quat_to_matrix(quat))
    return out
