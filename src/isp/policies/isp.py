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

``local_frame_skip=True`` (an addition to the paper, used by the CPU presets) concatenates the
regular-representation lift of the raw inputs, ``s^T v`` for each vector v and the scalars as
they are (the lift EquiDiff uses, :func:`~isp.nn.group_sampling.vectors_to_frames`), to the
per-element U-Net input (noisy action, 10 per step) and condition (proprioception, 11 per
observation step). For h in H the lift at s equals the original lift at h^-1 s, the same
permutation as the sampled signals, so H-equivariance stays exact. It gives the denoiser a linear
path from its noisy input to its output (``mean_s s (s^T v) = v``): a small network otherwise
spends its first thousands of steps learning to pass the gripper value through the SO(3)
activation (measured: none of it after 1,500 steps at the tiny size).

The observation is encoded once per ``predict_action`` (``encode_obs`` returns the sampled
condition), whatever the number of denoising steps.

Ablations (paper Table 3 and Appendix G) are switches on :class:`IspConfig`; the defaults are the
full method (see its docstring for the recipes of the paper's rows):

* ``sphere=False``: no projection and no spherical convolutions. The CNN's feature map
  (N, C, s, s) is flattened and an MLP gives an invariant vector f (N, c3); it enters the fusing
  SO(3) conv as degree-0 coefficients (a constant function on SO(3)), so after sampling the
  condition is ``A f + Conv(proprio)(s)``, i.e. [f shared by all s, proprio sampled on S] through an
  equivariant linear map, as EquiDiff builds it. H-equivariance stays exact.
* ``image_encoder="resnet"``: a plain ResNet-18 (GroupNorm, :mod:`isp.nn.resnet`; stride 8,
  average-pooled to the C8 CNN's map size) and a 1x1 conv give the feature map instead of the C8
  CNN (projection, correction and spherical convs kept).
  H-equivariance stays exact; the roll invariance of Proposition 2 is lost.
* ``equivariant_unet=False``: a standard ConditionalUnet1D on the raw 10-D normalised noisy action,
  conditioned on the fused SO(3) Fourier coefficients (N, obs_channels, so3_dim), flattened and
  mapped per observation step by one linear layer to obs_channels. Not equivariant.
* ``rotation_correction=False`` with ``action_frame="gripper"`` (Appendix G, delta control): the
  sphere coefficients stay in the camera frame (no D(R_x)), proprioception is taken in the current
  gripper frame ``(R_x^T (p_t - p_x), R_x^T R_t)`` and the action chunk is predicted in it,
  ``(R_x^T (p - p_x), R_x^T R, gripper)`` (positions in normalised units, i.e. divided by the
  normaliser's scale), and turned back into world actions in ``predict_action``. The network then
  sees nothing that a world rotation changes: the prediction is invariant and ``predict_action`` is
  equivariant to every g in SO(3). (``action_frame="gripper"`` with the correction on is allowed
  but neither equivariant nor invariant.) Ablated policies that are not world-frame H-equivariant
  report ``symmetry_group()`` = the identity alone.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from isp.errors import ConfigError
from isp.geometry.actions import ACTION_DIM
from isp.geometry.groups import (
    orbit_set,
    so3_orbit_grid,
    spread_offsets,
    symmetry_group,
)
from isp.geometry.harmonics import so3_dim
from isp.geometry.rotations import quat_to_matrix
from isp.nn.group_sampling import FrameDecoder, GroupSampler, IrrepsToSO3, vectors_to_frames
from isp.nn.image_encoder import C8ImageEncoder
from isp.nn.resnet import ResNet18Backbone
from isp.nn.sphere import (
    HarmonicTransform,
    ImageToSphereEncoder,
    OrthographicProjection,
    equivariance_correction,
)
from isp.nn.spherical_conv import S2Conv, SO3Activation, SO3Conv
from isp.policies.base import register_policy
from isp.policies.diffusion_base import DiffusionPolicyBase
from isp.policies.isp_config import ABLATIONS, IspConfig, IspSO2Config, IspSO3Config

#: per element and observation step, the proprioception's local-frame lift: 2 gripper values, 3 vectors
PROPRIO_LIFT_DIM = 2 + 3 * 3


class ResNetFeatureMap(nn.Module):
    """(N, C_in, S, S) -> (N, out_channels, s, s): plain ResNet-18 (GroupNorm, :mod:`isp.nn.resnet`)
    with stage strides (1, 2, 1, 1) (total stride 8: 76 px -> 10), average-pooled to the side ``s``
    of the C8 CNN's map (7 for 76 px), then a 1x1 conv and ReLU. So the ablation keeps the map size
    and the projection of the full method and changes only the encoder; it is not roll-equivariant."""

    STRIDES = (1, 2, 1, 1)

    def __init__(self, image_shape: tuple[int, int, int], out_channels: int, width: int = 64, pools: int = 3):
        super().__init__()
        self.backbone = ResNet18Backbone(width, in_channels=image_shape[0], strides=self.STRIDES)
        self.head = nn.Conv2d(self.backbone.out_channels, out_channels, 1)
        self.map_size = C8ImageEncoder.output_size(image_shape[1], pools)
        with torch.no_grad():
            side = int(self.backbone(torch.zeros(1, *image_shape)).shape[-1])
        if side < self.map_size:
            raise ConfigError(
                f"image_encoder 'resnet': its {side}x{side} map for images {tuple(image_shape)} is "
                f"smaller than the C8 CNN's {self.map_size}x{self.map_size}"
            )

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return F.relu(self.head(F.adaptive_avg_pool2d(self.backbone(images), self.map_size)))


class ResNetSphereEncoder(nn.Module):
    """:class:`~isp.nn.sphere.ImageToSphereEncoder` with a :class:`ResNetFeatureMap` in place of the C8 CNN
    (the same projection, harmonic transform and correction, the same methods and shapes)."""

    def __init__(
        self,
        image_shape: tuple[int, int, int],
        out_channels: int,
        width: int,
        nside: int,
        lmax: int,
        sigma: float,
        pools: int = 3,
    ):
        super().__init__()
        self.lmax = lmax
        self.cnn = ResNetFeatureMap(image_shape, out_channels, width, pools)
        self.projection = OrthographicProjection(self.cnn.map_size, nside, sigma)
        self.harmonics = HarmonicTransform(self.projection.points, lmax)

    def camera_coefficients(self, images: torch.Tensor) -> torch.Tensor:
        """(N, 3, S, S) -> (N, C, (lmax+1)^2) uncorrected coefficients (camera frame)."""
        return self.harmonics(F.relu(self.projection(self.cnn(images))))

    def correct(self, coefficients: torch.Tensor, rotations: torch.Tensor) -> torch.Tensor:
        return equivariance_correction(coefficients, rotations, self.lmax)

    def forward(self, images: torch.Tensor, rotations: torch.Tensor) -> torch.Tensor:
        """(N, 3, S, S), hand orientations (N, 3, 3) -> (N, C, (lmax+1)^2) world-frame coefficients."""
        return self.correct(self.camera_coefficients(images), rotations)


class FlatImageEncoder(nn.Module):
    """(N, 3, S, S) -> (N, channels) invariant features: a CNN's (N, C, s, s) map, flattened, then
    Linear -> ReLU -> Linear (the "no sphere" ablation)."""

    def __init__(self, cnn: nn.Module, cnn_channels: int, map_size: int, channels: int):
        super().__init__()
        self.cnn = cnn
        self.mlp = nn.Sequential(
            nn.Linear(cnn_channels * map_size**2, channels), nn.ReLU(), nn.Linear(channels, channels)
        )

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.mlp(self.cnn(images).flatten(1))


class IspPolicy(DiffusionPolicyBase):
    """The ISP denoiser Gamma(O, a, k) around DDPM/DDIM or flow matching (see the module docstring)."""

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
        c1, c2, c3 = c.sphere_channels
        if c.sphere:
            if c.image_encoder == "c8":
                self.sphere_encoder = ImageToSphereEncoder(
                    c.image_shape,
                    c.encoder_channels,
                    c.encoder_out_channels,
                    c.sphere_nside,
                    L,
                    c.projection_sigma,
                    field_norm=c.encoder_field_norm,
                    pools=c.encoder_pools,
                    activation=c.encoder_activation,
                )
            else:
                self.sphere_encoder = ResNetSphereEncoder(
                    c.image_shape,
                    c.encoder_out_channels,
                    c.resnet_width,
                    c.sphere_nside,
                    L,
                    c.projection_sigma,
                    c.encoder_pools,
                )
            self.image_branch = nn.Sequential(
                S2Conv(c.encoder_out_channels, c1, L),
                act(),
                SO3Conv(c1, c2, L),
                act(),
                SO3Conv(c2, c3, L),
                act(),
            )
        else:
            if c.image_encoder == "c8":
                cnn = C8ImageEncoder(
                    c.encoder_channels,
                    c.encoder_out_channels,
                    in_channels=c.image_shape[0],
                    field_norm=c.encoder_field_norm,
                    pools=c.encoder_pools,
                    activation=c.encoder_activation,
                )
            else:
                cnn = ResNetFeatureMap(c.image_shape, c.encoder_out_channels, c.resnet_width, c.encoder_pools)
            map_size = C8ImageEncoder.output_size(c.image_shape[1], c.encoder_pools)
            self.flat_encoder = FlatImageEncoder(cnn, c.encoder_out_channels, map_size, c3)
        self.proprio_embedding = IrrepsToSO3(2, 3, c.proprio_channels, L, grid, c.activation)
        self.fuse = SO3Conv(c3 + c.proprio_channels, c.obs_channels, L)
        if c.equivariant_unet:
            # noisy action embedding
            self.action_embedding = IrrepsToSO3(1, 3, c.action_embed_channels, L, grid, c.activation)
            self.action_conv = SO3Conv(c.action_embed_channels, c.action_channels, L)
            self.sampler = GroupSampler(S, L)
            # group-shared temporal U-Net, head and equivariant decoder
            skip_action, skip_proprio = (ACTION_DIM, PROPRIO_LIFT_DIM) if c.local_frame_skip else (0, 0)
            self.unet = self.build_unet(
                c.action_channels + skip_action, (c.obs_channels + skip_proprio) * c.n_obs_steps
            )
            self.head = nn.Linear(c.action_channels + skip_action, 1 + 3 * 3)
            self.decoder = FrameDecoder(S, 1, 3)
        else:
            # per observation step: flattened Fourier coefficients -> obs_channels
            self.flat_condition = nn.Linear(c.obs_channels * so3_dim(L), c.obs_channels)
            self.unet = self.build_unet(ACTION_DIM, c.obs_channels * c.n_obs_steps)

    def symmetry_group(self) -> torch.Tensor:
        """(|H|, 3, 3) float64: I60 for isp_so3, C8 about world z for isp_so2; the identity alone for
        the ablations that are not world-frame equivariant (``config.is_equivariant`` false)."""
        if not self.config.is_equivariant:
            return super().symmetry_group()
        return symmetry_group(self.config.group)

    def encode_obs(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Normalised, checked obs -> condition: (B, |S|, obs_channels * T) sampled on S, or
        (B, obs_channels * T) when ``equivariant_unet`` is off."""
        image = obs["image"]
        B, T = image.shape[:2]
        R = quat_to_matrix(obs["eef_quat"]).flatten(0, 1)  # (N, 3, 3)
        p = obs["eef_pos"].flatten(0, 1)
        if self.config.image_history or T == 1:
            x = self.encode_images(image.flatten(0, 1), R)  # (N, c3, so3_dim)
        else:  # the last step's image signal, shared by every step's fusion
            x = self.encode_images(image[:, -1], R.unflatten(0, (B, T))[:, -1]).repeat_interleave(T, 0)
        if not self.config.rotation_correction:  # proprioception in the current gripper frame
            p_x, R_x = (v.repeat_interleave(T, 0) for v in self.current_pose(obs))  # (N, 1, 3), (N, 1, 3, 3)
            R_xT = R_x[:, 0].transpose(-1, -2)
            p, R = (R_xT @ (p - p_x[:, 0])[..., None])[..., 0], R_xT @ R
        vectors = torch.stack([p, R[..., 0], R[..., 1]], -2)  # (N, 3, 3)
        q = self.proprio_embedding(obs["gripper_qpos"].flatten(0, 1), vectors)
        z = self.fuse(torch.cat([x, q], -2))  # (N, obs_channels, so3_dim)
        if not self.config.equivariant_unet:
            return self.flat_condition(z.flatten(1)).unflatten(0, (B, T)).flatten(1)  # (B, T obs_channels)
        values = self.sampler(z)  # (N, |S|, C)
        if self.config.local_frame_skip:
            values = torch.cat([values, self.local_frame_lift(obs["gripper_qpos"].flatten(0, 1), vectors)], -1)
        return values.unflatten(0, (B, T)).permute(0, 2, 1, 3).flatten(2)  # (B, |S|, T C)

    def local_frame_lift(self, scalars: torch.Tensor, vectors: torch.Tensor) -> torch.Tensor:
        """scalars (..., a), vectors (..., b, 3) -> (..., |S|, a + 3 b): the scalars and ``s^T v`` per element s."""
        S = self.decoder.S
        local = vectors_to_frames(vectors, S).transpose(-2, -3).flatten(-2)  # (..., |S|, 3 b)
        return torch.cat([scalars[..., None, :].expand(*local.shape[:-1], scalars.shape[-1]), local], -1)

    def encode_images(self, images: torch.Tensor, rotations: torch.Tensor) -> torch.Tensor:
        """(N, 3, S, S) and hand orientations (N, 3, 3) -> image signal (N, c3, so3_dim): the spherical
        branch, or the flat invariant features as degree-0 coefficients when ``sphere`` is off."""
        if not self.config.sphere:
            features = self.flat_encoder(images)  # (N, c3)
            return F.pad(features[..., None], (0, so3_dim(self.config.lmax) - 1))
        if self.config.rotation_correction:
            coefficients = self.sphere_encoder(images, rotations)
        else:
            coefficients = self.sphere_encoder.camera_coefficients(images)
        return self.image_branch(coefficients)

    def denoise_with_cond(self, cond: torch.Tensor, noisy_action: torch.Tensor, timestep: torch.Tensor) -> torch.Tensor:
        """cond (B, |S|, C T) (or (B, C T) without the equivariant U-Net), noisy action (B, horizon, 10),
        timestep (B,) -> noise (B, horizon, 10)."""
        if not self.config.equivariant_unet:
            return self.unet(noisy_action, timestep, cond)
        B = noisy_action.shape[0]
        n = self.n_elements
        vectors = noisy_action[..., :9].unflatten(-1, (3, 3))  # position, column 0, column 1
        # the action conv and the sampling on S as one product (SO3Conv.sampled)
        e = self.action_conv.sampled(
            self.action_embedding(noisy_action[..., 9:], vectors), self.sampler.wigner
        )  # (B, L, |S|, C)
        if self.config.local_frame_skip:
            e = torch.cat([e, self.local_frame_lift(noisy_action[..., 9:], vectors)], -1)
        e = e.permute(0, 2, 1, 3).flatten(0, 1)  # (B |S|, L, C)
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


__all__ = [
    "ABLATIONS",
    "FlatImageEncoder",
    "IspConfig",
    "IspPolicy",
    "IspSO2Config",
    "IspSO2Policy",
    "IspSO3Config",
    "IspSO3Policy",
    "ResNetFeatureMap",
    "ResNetSphereEncoder",
]
