"""Diffusion Policy's config, :class:`DiffusionPolicyConfig` (the paper's comparison sizes as defaults),
and its presets (``large``, ``delta``, ``tiny``, ``small``, ``cpu``). The model is
:mod:`isp.policies.diffusion_policy`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

from isp.policies.diffusion_config import CPU_OBSERVATION, DiffusionConfig

_TINY: dict[str, Any] = {
    "down_dims": (32, 64, 128),
    "step_embed_dim": 32,
    "resnet_width": 8,
    "num_keypoints": 8,
    "image_feature_dim": 16,
}


# CPU-scale learning: tiny's sizes, whole 48 px frames (no crop, as isp_so2 small) and the clean chunk as the
# target, which made the small denoiser fit its demos (docs/findings.md, "Why the presets are what they are")
_SMALL: dict[str, Any] = {**_TINY, "image_shape": (3, 48, 48), "prediction_type": "sample"}


@dataclasses.dataclass
class DiffusionPolicyConfig(DiffusionConfig):
    """Diffusion Policy sizes (defaults: the U-Net of the paper's comparison, 256/512/1024).

    Attributes:
        down_dims (from DiffusionConfig): 256/512/1024; the "large" preset has 512/1024/2048.
        resnet_width: channels of the first ResNet-18 stage (64 = the standard ResNet-18).
        num_keypoints: spatial-softmax keypoints K.
        image_feature_dim: image feature size per observation step.
        action_frame (from DiffusionConfig): "gripper" for the delta-control row of Appendix G
            (``--preset delta``).
    """

    presets: ClassVar[dict[str, dict[str, Any]]] = {
        "large": {"down_dims": (512, 1024, 2048)},
        "delta": {"action_frame": "gripper"},  # the paper's Appendix G row: chunks relative to the gripper
        "tiny": _TINY,
        "small": _SMALL,
        # isp_so2/isp_so3 "cpu"'s observation and actions, so that the CPU study compares networks, not inputs
        # (docs/findings.md, "Why the presets are what they are")
        "cpu": {**_SMALL, **CPU_OBSERVATION},
    }

    resnet_width: int = 64
    num_keypoints: int = 32
    image_feature_dim: int = 64
