"""EquiDiff's config, :class:`EquiDiffConfig` (the published MimicGen sizes as defaults), and its presets
(``small``, ``tiny``). The model is :mod:`isp.policies.equidiff`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

from isp.policies.diffusion_policy_config import DiffusionPolicyConfig


@dataclasses.dataclass
class EquiDiffConfig(DiffusionPolicyConfig):
    """EquiDiff sizes (defaults: the published MimicGen config).

    Attributes:
        group_order: N of the cyclic group C_N about world z.
        down_dims: channels of the group-shared U-Net per level (512/1024/2048 as published;
            preset "small": 256/512/1024).
        action_embed_dim: channels of the lifted action per group element.
        enc_hidden: observation feature size per group element and observation step.
        kernel_size, n_groups, step_embed_dim: U-Net settings (DiffusionConfig's).
        resnet_width, num_keypoints, image_feature_dim (DiffusionPolicyConfig's): the invariant
            image encoder.
    """

    presets: ClassVar[dict[str, dict[str, Any]]] = {
        "small": {"down_dims": (256, 512, 1024)},
        "tiny": {
            "down_dims": (32, 64, 128),
            "step_embed_dim": 32,
            "action_embed_dim": 16,
            "enc_hidden": 16,
            "resnet_width": 8,
            "num_keypoints": 8,
            "image_feature_dim": 16,
        },
    }

    group_order: int = 8
    down_dims: tuple[int, ...] = (512, 1024, 2048)
    action_embed_dim: int = 64
    enc_hidden: int = 128
