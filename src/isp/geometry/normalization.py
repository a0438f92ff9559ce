"""Position normalisation that commutes with rotations about the workspace centre.

    p_normalised = (p - c) / s

with ONE scale s shared by x, y and z (per-axis min-max scaling would not commute with
rotations). 6-D rotation columns, gripper values and quaternions are left as they are, so a
rotation about c in world units is the same rotation about 0 in normalised units.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from isp.geometry.actions import POSITION


@dataclass(frozen=True)
class PositionNormalizer:
    """Centre c (3,) in metres and the shared scale s > 0 (metres per normalised unit)."""

    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale: float = 1.0

    def __post_init__(self) -> None:
        if len(self.center) != 3:
            raise ValueError(f"PositionNormalizer.center must have 3 entries, got {self.center!r}")
        if not (self.scale > 0 and self.scale < float("inf")):
            raise ValueError(f"PositionNormalizer.scale must be positive and finite, got {self.scale!r}")

    def to_dict(self) -> dict:
        return {"center": list(self.center), "scale": float(self.scale)}

    @classmethod
    def from_dict(cls, data: dict) -> PositionNormalizer:
        return cls(center=tuple(float(v) for v in data["center"]), scale=float(data["scale"]))


def normalize_positions(p: torch.Tensor, center: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return (p - center.to(p)) / scale.to(p)


def unnormalize_positions(p: torch.Tensor, center: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return p * scale.to(p) + center.to(p)


def normalize_action(action: torch.Tensor, center: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """(..., 10) world-frame action -> normalised (only the position block changes)."""
    return torch.cat([normalize_positions(action[..., POSITION], center, scale), action[..., 3:]], -1)


def unnormalize_action(action: torch.Tensor, center: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`normalize_action`."""
    return torch.cat([unnormalize_positions(action[..., POSITION], center, scale), action[..., 3:]], -1)


def normalize_observation(
    obs: dict[str, torch.Tensor], center: torch.Tensor, scale: torch.Tensor
) -> dict[str, torch.Tensor]:
    """Shift and scale ``eef_pos``; every other key passes through."""
    out = dict(obs)
    out["eef_pos"] = normalize_positions(obs["eef_pos"], center, scale)
    return out
