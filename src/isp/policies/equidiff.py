"""EquiDiff (Wang et al. 2024), the eye-in-hand variant the paper compares with: C8 about world z.

The eye-in-hand image does not change under a world rotation, so a standard ResNet-18 encoder
(GroupNorm, spatial softmax) gives INVARIANT features f, the same for every group element.
Everything else is lifted to functions on C8 = {h_0, ..., h_7} (rotations by 2 pi k / 8 about z):
for each h the vectors (eef position, rotation columns, action position and columns) are
expressed in the frame of h, v -> h^-1 v, and scalars (gripper) are copied:

    cond(h) = MLP([f_t, h^-1 p_t, h^-1 c1_t, h^-1 c2_t, q_t])   for t = 1..T, concatenated
    e(h)    = ReLU(W [h^-1 a_pos, h^-1 a_c1, h^-1 a_c2, a_grip])  per action step
    u(h)    = Linear(UNet(e(h), k, cond(h)))                       one U-Net over B * 8 sequences

and the equivariant decoder averages back: vectors (1/8) sum_h h u_vec(h), scalars the mean of
u_scalar(h). A world rotation g in C8 permutes the lifted inputs (h -> g^-1 h), so
denoise(g O, g a, k) = g denoise(O, a, k) exactly. This is the same lifting as EquiDiff's escnn
regular-representation embedding and output layer (an equivariant linear map from a vector to
a regular field is w . (h^-1 v), and from regular fields back to a vector sum_h h M u(h)), with
the same group-shared ConditionalUnet1D in between; EquiDiff's equivariant image encoder is
replaced by the invariant one, as the eye-in-hand comparison requires.
"""

from __future__ import annotations

import torch
from torch import nn

from isp.geometry.actions import ACTION_DIM
from isp.geometry.groups import cyclic_group_z
from isp.nn.group_sampling import FrameDecoder, vectors_to_frames
from isp.policies.base import register_policy
from isp.policies.diffusion_base import DiffusionPolicyBase
from isp.policies.diffusion_policy import (
    PROPRIO_DIM,
    encode_images,
    image_encoder_for,
    proprio_features,
)
from isp.policies.equidiff_config import EquiDiffConfig

# 3-vector blocks of the proprioception [pos, c1, c2, gripper(2)] and of the action [pos, c1, c2, gripper]
_VECTOR_BLOCKS = 3


@register_policy
class EquiDiff(DiffusionPolicyBase):
    """Invariant image features + C_N-lifted proprioception and action + shared U-Net + averaging decoder."""

    name = "equidiff"
    config_class = EquiDiffConfig
    config: EquiDiffConfig

    def __init__(self, config: EquiDiffConfig):
        super().__init__(config)
        # per element u(h) = [gripper, pos, c1, c2] -> (mean_h u_grip(h), (1/|H|) sum_h h u_vec(h));
        # the decoder also holds the group matrices (float64-exact after .double())
        self.decoder = FrameDecoder(cyclic_group_z(config.group_order), n_scalars=1, n_vectors=_VECTOR_BLOCKS)
        self.image_encoder = image_encoder_for(config)
        hidden = config.enc_hidden
        self.obs_mlp = nn.Sequential(
            nn.Linear(config.image_feature_dim + PROPRIO_DIM, hidden), nn.Mish(), nn.Linear(hidden, hidden)
        )
        self.action_embed = nn.Sequential(nn.Linear(ACTION_DIM, config.action_embed_dim), nn.ReLU())
        self.unet = self.build_unet(config.action_embed_dim, config.n_obs_steps * hidden)
        self.action_out = nn.Linear(config.action_embed_dim, ACTION_DIM)

    def symmetry_group(self) -> torch.Tensor:
        return cyclic_group_z(self.config.group_order)

    @property
    def group(self) -> torch.Tensor:
        return self.decoder.S

    def lift(self, x: torch.Tensor) -> torch.Tensor:
        """(B, L, 3k + s) with k leading 3-vectors -> (B, |H|, L, 3k + s): vectors h^-1 v, scalars copied."""
        B, L, D = x.shape
        G = self.group.shape[0]
        vectors = vectors_to_frames(
            x[..., : 3 * _VECTOR_BLOCKS].unflatten(-1, (_VECTOR_BLOCKS, 3)), self.group
        )  # (B, L, k, G, 3)
        lifted = vectors.permute(0, 3, 1, 2, 4).flatten(-2)  # (B, G, L, 3k)
        scalars = x[:, None, :, 3 * _VECTOR_BLOCKS :].expand(B, G, L, D - 3 * _VECTOR_BLOCKS)
        return torch.cat([lifted, scalars], dim=-1)

    def encode_obs(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Normalised obs -> (B * |H|, T * enc_hidden) per-element condition."""
        G = self.group.shape[0]
        image = encode_images(self.image_encoder, obs["image"])  # (B, T, F), invariant
        proprio = self.lift(proprio_features(obs))  # (B, G, T, 11)
        B, _, T, _ = proprio.shape
        features = torch.cat([image[:, None].expand(B, G, T, image.shape[-1]), proprio], dim=-1)
        return self.obs_mlp(features).reshape(B * G, -1)

    def repeat_cond(self, cond: torch.Tensor, k: int) -> torch.Tensor:
        """(B |H|, C) -> (B k |H|, C): every sample's |H| rows repeated as one block."""
        G = self.group.shape[0]
        return cond.unflatten(0, (-1, G)).repeat_interleave(k, 0).flatten(0, 1)

    def denoise_with_cond(self, cond: torch.Tensor, noisy_action: torch.Tensor, timestep: torch.Tensor) -> torch.Tensor:
        B, L, _ = noisy_action.shape
        G = self.group.shape[0]
        embedded = self.action_embed(self.lift(noisy_action)).reshape(B * G, L, -1)
        timestep = torch.as_tensor(timestep, device=noisy_action.device).expand(B).repeat_interleave(G)
        u = self.action_out(self.unet(embedded, timestep, cond)).view(B, G, L, ACTION_DIM)
        gripper, vectors = self.decoder(u.transpose(1, 2))  # (B, L, 1), (B, L, 3, 3)
        return torch.cat([vectors.flatten(-2), gripper], dim=-1)
