"""Diffusion Policy (Chi et al. 2023), the CNN variant, as the paper's main baseline.

Per observation step t: a ResNet-18 image feature (GroupNorm, spatial softmax, shared over
steps) concatenated with the proprioception [eef_pos (normalised), R[:, 0], R[:, 1] from
eef_quat, gripper_qpos] (11 values); the T steps flattened form the global condition of the
1-D conditional U-Net, which predicts the noise of the whole action chunk. No symmetry is
built in (``symmetry_group`` is the identity only); the trainer's z-rotation augmentation is
its only source of rotation robustness.
"""

from __future__ import annotations

import torch

from isp.geometry.actions import ACTION_DIM
from isp.geometry.rotations import matrix_to_rot6d, quat_to_matrix
from isp.nn.resnet import ResNetImageEncoder
from isp.policies.base import register_policy
from isp.policies.diffusion_base import DiffusionPolicyBase
from isp.policies.diffusion_policy_config import DiffusionPolicyConfig

PROPRIO_DIM = 11


def proprio_features(obs: dict[str, torch.Tensor]) -> torch.Tensor:
    """Normalised obs -> (B, T, 11) = [eef_pos (3), R[:, 0] (3), R[:, 1] (3), gripper_qpos (2)]."""
    rot6d = matrix_to_rot6d(quat_to_matrix(obs["eef_quat"]))
    return torch.cat([obs["eef_pos"], rot6d, obs["gripper_qpos"]], dim=-1)


def encode_images(encoder: ResNetImageEncoder, image: torch.Tensor) -> torch.Tensor:
    """(B, T, 3, H, W) -> (B, T, F), one encoder pass over all B * T frames."""
    B, T = image.shape[:2]
    return encoder(image.flatten(0, 1)).view(B, T, -1)


def image_encoder_for(config: DiffusionPolicyConfig) -> ResNetImageEncoder:
    """The ResNet-18 image encoder of a config's ``image_feature_dim``, ``resnet_width``, ``num_keypoints``."""
    return ResNetImageEncoder(config.image_feature_dim, config.resnet_width, config.num_keypoints)


@register_policy
class DiffusionPolicy(DiffusionPolicyBase):
    """ResNet-18 + proprioception -> global condition -> ConditionalUnet1D (epsilon)."""

    name = "diffusion_policy"
    config_class = DiffusionPolicyConfig
    config: DiffusionPolicyConfig

    def __init__(self, config: DiffusionPolicyConfig):
        super().__init__(config)
        self.image_encoder = image_encoder_for(config)
        cond_dim = config.n_obs_steps * (config.image_feature_dim + PROPRIO_DIM)
        self.unet = self.build_unet(ACTION_DIM, cond_dim)

    def encode_obs(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Normalised obs -> (B, T * (F + 11)) global condition."""
        features = torch.cat([encode_images(self.image_encoder, obs["image"]), proprio_features(obs)], dim=-1)
        return features.flatten(1)

    def denoise_with_cond(self, cond: torch.Tensor, noisy_action: torch.Tensor, timestep: torch.Tensor) -> torch.Tensor:
        return self.unet(noisy_action, timestep, cond)
