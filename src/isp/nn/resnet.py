"""ResNet-18 image encoder with GroupNorm and a spatial-softmax keypoint head (Diffusion Policy's).

Backbone: the ResNet-18 layout of He et al. (7x7 stride-2 stem, 3x3 max-pool, four stages of two
basic blocks with ``width * (1, 2, 4, 8)`` channels, stride 2 from the second stage on), with
every BatchNorm replaced by GroupNorm (``channels // 16`` groups, as Diffusion Policy does so
that the EMA of weights is meaningful), no global pooling and no classifier.

Head (robomimic's spatial softmax): a 1x1 convolution to K keypoint maps m_k, a softmax over
the pixels of each map, and the expected image coordinates

    (x_k, y_k) = sum_ij softmax(m_k)_ij (u_j, v_i),   u, v in linspace(-1, 1),

flattened to 2K values and mapped by a linear layer to the feature size.
"""

from __future__ import annotations

import torch
from torch import nn


def group_norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(max(1, channels // 16), channels)


class BasicBlock(nn.Module):
    """(N, C_in, H, W) -> (N, C_out, H/s, W/s): two 3x3 convolutions and a shortcut."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=False)
        self.norm1 = group_norm(out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, padding=1, bias=False)
        self.norm2 = group_norm(out_channels)
        self.relu = nn.ReLU(inplace=True)
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride=stride, bias=False), group_norm(out_channels)
            )
        else:
            self.shortcut = nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.relu(self.norm1(self.conv1(x)))
        h = self.norm2(self.conv2(h))
        return self.relu(h + self.shortcut(x))


class ResNet18Backbone(nn.Module):
    """(N, 3, H, W) -> (N, 8 * width, ~H/32, ~W/32) feature map (``strides`` of the four stages:
    the standard (1, 2, 2, 2); fewer halvings keep a larger map)."""

    def __init__(self, width: int = 64, in_channels: int = 3, strides: tuple[int, int, int, int] = (1, 2, 2, 2)):
        super().__init__()
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, width, 7, stride=2, padding=3, bias=False),
            group_norm(width),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, stride=2, padding=1),
        )
        stages = []
        channels = width
        for mult, stride in zip((1, 2, 4, 8), strides):
            out = width * mult
            stages.append(nn.Sequential(BasicBlock(channels, out, stride), BasicBlock(out, out)))
            channels = out
        self.stages = nn.Sequential(*stages)
        self.out_channels = channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.stages(self.stem(x))


class SpatialSoftmax(nn.Module):
    """(N, C, H, W) -> (N, 2K) expected (x, y) of K softmax keypoint maps, in [-1, 1]."""

    def __init__(self, in_channels: int, num_keypoints: int = 32):
        super().__init__()
        self.keypoints = nn.Conv2d(in_channels, num_keypoints, 1)
        self.num_keypoints = num_keypoints

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        N, _, H, W = x.shape
        attention = self.keypoints(x).flatten(2).softmax(-1).view(N, self.num_keypoints, H, W)
        u = torch.linspace(-1.0, 1.0, W, device=x.device, dtype=x.dtype)
        v = torch.linspace(-1.0, 1.0, H, device=x.device, dtype=x.dtype)
        kx = (attention.sum(2) * u).sum(-1)  # marginal over rows, then E[u]
        ky = (attention.sum(3) * v).sum(-1)
        return torch.stack([kx, ky], dim=-1).flatten(1)


class ResNetImageEncoder(nn.Module):
    """(N, 3, H, W) image in [0, 1] -> (N, feature_dim): ResNet-18 + spatial softmax + linear."""

    def __init__(self, feature_dim: int = 64, width: int = 64, num_keypoints: int = 32):
        super().__init__()
        self.backbone = ResNet18Backbone(width)
        self.pool = SpatialSoftmax(self.backbone.out_channels, num_keypoints)
        self.project = nn.Linear(2 * num_keypoints, feature_dim)
        self.feature_dim = feature_dim

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.project(self.pool(self.backbone(image)))
