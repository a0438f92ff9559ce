"""ISP ablations (paper Table 3 and Appendix G) as config switches on ``isp_so3_ablation`` /
``isp_so2_ablation``: the ISP policies of :mod:`isp.policies.isp` with parts swapped out.

* ``sphere=False`` - no projection onto the sphere and no spherical convolutions: the C8 CNN's
  invariant feature map is flattened and mapped by an MLP to ``sphere_channels[-1]`` invariant
  channels, which enter the fused SO(3) signal as degree-0 (constant) coefficients. The denoiser
  stays exactly H-equivariant (only proprioception carries orientation).
* ``equivariant_encoder=False`` - a plain ResNet-18 (GroupNorm; strides 1, 2, 1, 1, average-pooled
  to the C8 encoder's map size) instead of the C8-equivariant CNN, before the same projection.
  H-equivariance of the denoiser stays exact; the roll invariance (Proposition 2) is lost.
* ``equivariant_unet=False`` - a standard ConditionalUnet1D on the raw 10-D noisy action, its
  global condition a linear map of the observation signal sampled on S (flattened): not
  equivariant.
* ``rotation_correction=False`` - the image coefficients stay in the camera frame (no D(R_x)), as
  the delta-action variant of Appendix G (the actions themselves come from the data pipeline):
  not equivariant.

All switches on gives exactly ``isp_so3`` / ``isp_so2`` (same weights, same outputs).
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from isp.geometry.actions import ACTION_DIM
from isp.geometry.harmonics import so3_dim
from isp.nn.resnet import ResNet18Backbone
from isp.nn.sphere import ImageToSphereEncoder
from isp.nn.unet1d import ConditionalUnet1D
from isp.policies.base import register_policy
from isp.policies.isp import IspConfig, IspPolicy, IspSO2Config, IspSO3Config


@dataclasses.dataclass
class AblationSwitches:
    """Each switch off removes one part of ISP (see the module docstring)."""

    sphere: bool = True
    equivariant_encoder: bool = True
    equivariant_unet: bool = True
    rotation_correction: bool = True
    plain_resnet_width: int = 64  # first-stage channels of the plain ResNet-18 (equivariant_encoder=False)


@dataclasses.dataclass
class IspSO3AblationConfig(IspSO3Config, AblationSwitches):
    """ISP-SO(3) with ablation switches."""

    presets: ClassVar[dict[str, dict[str, Any]]] = {"tiny": {**IspSO3Config.presets["tiny"], "plain_resnet_width": 8}}


@dataclasses.dataclass
class IspSO2AblationConfig(IspSO2Config, AblationSwitches):
    """ISP-SO(2) with ablation switches."""

    presets: ClassVar[dict[str, dict[str, Any]]] = {"tiny": {**IspSO2Config.presets["tiny"], "plain_resnet_width": 8}}


class PlainCNN(nn.Module):
    """(N, 3, S, S) -> (N, out_channels, s, s): ResNet-18 (strides 1, 2, 1, 1), 1x1 conv, average pool to s."""

    def __init__(self, out_channels: int, map_size: int, width: int = 64):
        super().__init__()
        self.backbone = ResNet18Backbone(width, strides=(1, 2, 1, 1))
        self.head = nn.Conv2d(self.backbone.out_channels, out_channels, 1)
        self.map_size = map_size

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        x = self.backbone(image)
        if x.shape[-1] < self.map_size:
            raise ValueError(f"PlainCNN: feature map {tuple(x.shape[-2:])} is smaller than the projection's {self.map_size}")
        return self.head(F.adaptive_avg_pool2d(x, self.map_size))


class FlatImageFeatures(nn.Module):
    """Image -> (N, channels, so3_dim) degree-0 SO(3) coefficients from the flattened CNN map (no sphere)."""

    def __init__(self, cnn: nn.Module, cnn_channels: int, map_size: int, channels: int, lmax: int):
        super().__init__()
        self.cnn = cnn
        self.mlp = nn.Sequential(nn.Linear(cnn_channels * map_size**2, channels), nn.ReLU(), nn.Linear(channels, channels))
        self.dim = so3_dim(lmax)

    def forward(self, images: torch.Tensor, rotations: torch.Tensor) -> torch.Tensor:
        features = self.mlp(self.cnn(images).flatten(1))  # (N, C), invariant
        return F.pad(features[..., None], (0, self.dim - 1))  # only the l = 0 coefficient


class CameraFrameSphere(nn.Module):
    """An :class:`ImageToSphereEncoder` without the equivariance correction (camera-frame coefficients)."""

    def __init__(self, encoder: ImageToSphereEncoder):
        super().__init__()
        self.encoder = encoder

    def forward(self, images: torch.Tensor, rotations: torch.Tensor) -> torch.Tensor:
        return self.encoder.camera_coefficients(images)


class IspAblationPolicy(IspPolicy):
    """ISP with the parts switched off in the config replaced as described in the module docstring."""

    config: IspConfig

    def __init__(self, config: IspConfig):
        super().__init__(config)
        c = config
        sphere = self.sphere_encoder
        if not c.equivariant_encoder:
            sphere.cnn = PlainCNN(c.encoder_out_channels, sphere.map_size, c.plain_resnet_width)
        if not c.sphere:
            self.sphere_encoder = FlatImageFeatures(sphere.cnn, c.encoder_out_channels, sphere.map_size, c.sphere_channels[-1], c.lmax)
            self.image_branch = nn.Identity()
        elif not c.rotation_correction:
            self.sphere_encoder = CameraFrameSphere(sphere)
        if not c.equivariant_unet:
            cond_dim = c.obs_channels * c.n_obs_steps
            self.cond_proj = nn.Linear(self.n_elements * cond_dim, cond_dim)
            self.unet = ConditionalUnet1D(ACTION_DIM, cond_dim, c.down_dims, c.kernel_size, c.n_groups, c.step_embed_dim)
            self.action_embedding = self.action_conv = self.head = None

    def denoise_with_cond(self, cond: torch.Tensor, noisy_action: torch.Tensor, timestep: torch.Tensor) -> torch.Tensor:
        if self.config.equivariant_unet:
            return super().denoise_with_cond(cond, noisy_action, timestep)
        timestep = torch.as_tensor(timestep, device=noisy_action.device).expand(noisy_action.shape[0])
        return self.unet(noisy_action, timestep, self.cond_proj(cond.flatten(1)))


@register_policy
class IspSO3AblationPolicy(IspAblationPolicy):
    name = "isp_so3_ablation"
    config_class = IspSO3AblationConfig


@register_policy
class IspSO2AblationPolicy(IspAblationPolicy):
    name = "isp_so2_ablation"
    config_class = IspSO2AblationConfig


__all__ = ["AblationSwitches", "IspSO3AblationConfig", "IspSO2AblationConfig", "IspAblationPolicy"]
