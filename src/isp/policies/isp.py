"""Image-to-Sphere Policy (ISP): the SO(3)- (``isp_so3``, H = I60) and SO(2)- (``isp_so2``, H = C8
about world z) equivariant diffusion policies of the paper.

Observation encoder, per observation step (N = B T samples), all in SO(3) Fourier space (lmax 6):

    image, R_x  --C8 CNN, projection, SH, D(R_x) (isp.nn.sphere)-->  c (N, 1024, 49) world frame
    c  --S2Conv-> 64 --act-> --SO3Conv-> 64 --act-> --SO3Conv-> 128 --act->           image part
    [q (2x0e); p, R_x e0, R_x e1 (3x1e)]  --IrrepsEmbedding-> 32 (lmax 1) --act-> lmax 6  proprio
    concat (160)  --SO3Conv->  128  --sample on S->  (B, |S|, 128 T)                   condition

Noisy action, per time step: [gripper (1x0e); position, column 0, column 1 (3x1e)] -> 16 (lmax 1)
-> act -> lmax 6 -> SO3Conv -> 64 -> sampled on S: (B |S|, horizon, 64). One ConditionalUnet1D
(shared weights) runs on all B |S| sequences; a shared linear head gives per element 1 scalar and
3 vectors in the local frame of s; :class:`~isp.nn.group_sampling.FrameDecoder` averages them back
(scalars: mean; vectors: mean_s s u(s)) to the 10-D noise [position, column 0, column 1, gripper].

S = H * offsets (``sampling_offsets`` spread offsets, the identity first; 1 gives S = H as in the
paper). The activation grid is a union of H-orbits, so for g in H the whole denoiser satisfies
``denoise(g O, g a, k) = g denoise(O, a, k)`` to rounding (tests/policies/test_isp.py). One
deviation from the published description: an SO(3) activation follows the image branch's last
SO(3) conv (64 -> 128), so the fusing conv does not compose two linear maps.

The observation is encoded once per ``predict_action`` (``encode_obs`` returns the sampled
condition), whatever the number of denoising steps.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import torch
from torch import nn

from isp.errors import ConfigError
from isp.geometry.groups import orbit_set, so3_orbit_grid, spread_offsets, symmetry_group
from isp.geometry.rotations import quat_to_matrix
from isp.nn.group_sampling import FrameDecoder, GroupSampler, IrrepsToSO3
from isp.nn.sphere import ImageToSphereEncoder
from isp.nn.spherical_conv import ACTIVATIONS, S2Conv, SO3Activation, SO3Conv
from isp.nn.unet1d import ConditionalUnet1D
from isp.policies.base import register_policy
from isp.policies.diffusion import DiffusionConfig, DiffusionPolicyBase

_TINY: dict[str, Any] = {
    "image_shape": (3, 44, 44),
    "encoder_channels": (1, 1, 1, 1, 1),
    "encoder_out_channels": 8,
    "sphere_nside": 4,
    "lmax": 3,
    "sphere_channels": (8, 8, 8),
    "proprio_channels": 4,
    "obs_channels": 8,
    "action_embed_channels": 4,
    "action_channels": 8,
    "activation_grid_points": 600,
    "down_dims": (8, 16),
    "step_embed_dim": 16,
}


@dataclasses.dataclass
class IspConfig(DiffusionConfig):
    """ISP sizes; the defaults are the paper's (reference.md section 2).

    Attributes:
        group: the symmetry group H, "I60" or "C<N>" (cyclic about world z).
        sampling_offsets: number of H-orbits in the sampling set S (|S| = |H| * sampling_offsets).
        lmax: band limit of every spherical and SO(3) signal.
        encoder_channels: regular C8 fields of the CNN's lifting layer and 4 stages.
        encoder_out_channels: invariant CNN channels (= sphere signal channels).
        sphere_nside: HEALPix resolution of the projection hemisphere (8: 400 points).
        projection_sigma: width of the projection's Gaussian initialisation.
        sphere_channels: output channels of the S2 conv and the two SO(3) convs of the image branch.
        proprio_channels: channels of the proprioception embedding.
        obs_channels: channels of the fused observation signal (condition per element and step).
        action_embed_channels, action_channels: the action embedding before / after its SO(3) conv.
        activation: "relu" or "silu", the pointwise SO(3) nonlinearity.
        activation_grid_points: size of the SO(3) activation grid (rounded up to whole H-orbits).
        down_dims, kernel_size, n_groups, step_embed_dim: the ConditionalUnet1D.
    """

    presets: ClassVar[dict[str, dict[str, Any]]] = {"tiny": _TINY}

    group: str = "I60"
    sampling_offsets: int = 1
    lmax: int = 6
    encoder_channels: tuple[int, ...] = (16, 16, 32, 64, 128)
    encoder_out_channels: int = 1024
    sphere_nside: int = 8
    projection_sigma: float = 0.2
    sphere_channels: tuple[int, ...] = (64, 64, 128)
    proprio_channels: int = 32
    obs_channels: int = 128
    action_embed_channels: int = 16
    action_channels: int = 64
    activation: str = "relu"
    activation_grid_points: int = 2880
    down_dims: tuple[int, ...] = (256, 512, 1024)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 128

    def __post_init__(self) -> None:
        super().__post_init__()
        try:
            symmetry_group(self.group)
        except ValueError as exc:
            raise ConfigError(f"config key 'group': {exc}") from None
        if self.activation not in ACTIVATIONS:
            raise ConfigError(f"config key 'activation': {self.activation!r} is not one of {', '.join(ACTIVATIONS)}")
        if len(self.sphere_channels) != 3:
            raise ConfigError(f"config key 'sphere_channels': expected 3 channel counts, got {self.sphere_channels}")
        if self.sampling_offsets < 1 or self.lmax < 1:
            raise ConfigError(f"sampling_offsets and lmax must be >= 1, got {self.sampling_offsets} and {self.lmax}")
        if self.horizon % 2 ** (len(self.down_dims) - 1):
            raise ConfigError(f"horizon {self.horizon} must be divisible by 2^(len(down_dims) - 1) = {2 ** (len(self.down_dims) - 1)}")


@dataclasses.dataclass
class IspSO3Config(IspConfig):
    """ISP-SO(3): H = I60, two observation steps."""

    presets: ClassVar[dict[str, dict[str, Any]]] = {"tiny": _TINY}
    group: str = "I60"
    n_obs_steps: int = 2


@dataclasses.dataclass
class IspSO2Config(IspConfig):
    """ISP-SO(2): H = C8 about world z, one observation step."""

    presets: ClassVar[dict[str, dict[str, Any]]] = {"tiny": _TINY}
    group: str = "C8"
    n_obs_steps: int = 1


class IspPolicy(DiffusionPolicyBase):
    """The ISP denoiser Gamma(O, a, k) around DDPM/DDIM (see the module docstring)."""

    config: IspConfig

    def __init__(self, config: IspConfig):
        super().__init__(config)
        c = config
        H = symmetry_group(c.group)
        S = orbit_set(H, spread_offsets(H, c.sampling_offsets, seed=1))
        grid = so3_orbit_grid(H, c.activation_grid_points, c.lmax, seed=0)
        self.n_elements = len(S)
        L = c.lmax

        def act() -> SO3Activation:
            return SO3Activation(L, L, grid, c.activation)

        # observation encoder
        self.sphere_encoder = ImageToSphereEncoder(
            c.image_shape, c.encoder_channels, c.encoder_out_channels, c.sphere_nside, L, c.projection_sigma
        )
        c1, c2, c3 = c.sphere_channels
        self.image_branch = nn.Sequential(
            S2Conv(c.encoder_out_channels, c1, L), act(),
            SO3Conv(c1, c2, L), act(),
            SO3Conv(c2, c3, L), act(),
        )
        self.proprio_embedding = IrrepsToSO3(2, 3, c.proprio_channels, L, grid, c.activation)
        self.fuse = SO3Conv(c3 + c.proprio_channels, c.obs_channels, L)
        # noisy action embedding
        self.action_embedding = IrrepsToSO3(1, 3, c.action_embed_channels, L, grid, c.activation)
        self.action_conv = SO3Conv(c.action_embed_channels, c.action_channels, L)
        self.sampler = GroupSampler(S, L)
        # group-shared temporal U-Net, head and equivariant decoder
        self.unet = ConditionalUnet1D(
            c.action_channels, c.obs_channels * c.n_obs_steps, c.down_dims, c.kernel_size, c.n_groups, c.step_embed_dim
        )
        self.head = nn.Linear(c.action_channels, 1 + 3 * 3)
        self.decoder = FrameDecoder(S, 1, 3)

    def symmetry_group(self) -> torch.Tensor:
        """(|H|, 3, 3) float64: I60 for isp_so3, C8 about world z for isp_so2."""
        return symmetry_group(self.config.group)

    def encode_obs(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Normalised, checked obs -> condition (B, |S|, obs_channels * T) sampled on S."""
        image = obs["image"]
        B, T = image.shape[:2]
        R = quat_to_matrix(obs["eef_quat"]).flatten(0, 1)  # (N, 3, 3)
        x = self.image_branch(self.sphere_encoder(image.flatten(0, 1), R))  # (N, c3, so3_dim)
        vectors = torch.stack([obs["eef_pos"].flatten(0, 1), R[..., 0], R[..., 1]], -2)  # (N, 3, 3)
        p = self.proprio_embedding(obs["gripper_qpos"].flatten(0, 1), vectors)
        z = self.fuse(torch.cat([x, p], -2))  # (N, obs_channels, so3_dim)
        values = self.sampler(z).unflatten(0, (B, T))  # (B, T, |S|, C)
        return values.permute(0, 2, 1, 3).flatten(2)

    def denoise_with_cond(self, cond: torch.Tensor, noisy_action: torch.Tensor, timestep: torch.Tensor) -> torch.Tensor:
        """cond (B, |S|, C T), noisy action (B, horizon, 10), timestep (B,) -> noise (B, horizon, 10)."""
        B, L = noisy_action.shape[:2]
        n = self.n_elements
        vectors = noisy_action[..., :9].unflatten(-1, (3, 3))  # position, column 0, column 1
        e = self.action_conv(self.action_embedding(noisy_action[..., 9:], vectors))  # (B, L, C, so3_dim)
        e = self.sampler(e).permute(0, 2, 1, 3).flatten(0, 1)  # (B |S|, L, C)
        timestep = torch.as_tensor(timestep, device=noisy_action.device)
        if timestep.ndim == 0:
            timestep = timestep.expand(B)
        u = self.unet(e, timestep.repeat_interleave(n), cond.flatten(0, 1))  # (B |S|, L, C)
        u = self.head(u).unflatten(0, (B, n)).transpose(1, 2)  # (B, L, |S|, 10)
        scalars, vectors = self.decoder(u)  # (B, L, 1), (B, L, 3, 3)
        return torch.cat([vectors.flatten(-2), scalars], -1)


@register_policy
class IspSO3Policy(IspPolicy):
    name = "isp_so3"
    config_class = IspSO3Config


@register_policy
class IspSO2Policy(IspPolicy):
    name = "isp_so2"
    config_class = IspSO2Config


__all__ = ["IspConfig", "IspSO3Config", "IspSO2Config", "IspPolicy", "IspSO3Policy", "IspSO2Policy"]
