"""ACT: Action Chunking with Transformers (Zhao et al. 2023), a CVAE over action chunks.

Training: a transformer encoder (the CVAE encoder) reads [CLS, proprio, a_1 .. a_H] and gives
q(z | a, proprio) = N(mu, diag(exp(logvar))); z = mu + exp(logvar / 2) eps. The policy (the CVAE
decoder) is a transformer encoder over [z token, proprio tokens, image tokens] (image tokens =
ResNet-18 feature-map cells projected to the hidden size, with 2-D sinusoidal positions) and a
transformer decoder with H learned queries that outputs the chunk. Loss:

    L = mean |a_hat - a|  +  kl_weight * mean_batch sum_j KL(N(mu_j, sigma_j^2) || N(0, 1)).

Inference: z = 0. Optional temporal ensembling (ACT's): every call predicts a whole chunk; the
action of a step is the average of all stored chunks' predictions for it, weighted exp(-m i)
with i = 0 for the oldest, and its rotation columns re-orthonormalised; the chunks live until
they no longer cover a future step and :meth:`reset` clears them (call it between episodes).

Differences from the published ACT: the ResNet-18 is our GroupNorm one trained from scratch
(no ImageNet weights are downloaded), positions are added once at the input of PyTorch's
post-norm transformer layers (DETR adds them in every layer), and normalisation is the
project's rotation-compatible position normaliser instead of per-dimension mean/std.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import nn

from isp.geometry.actions import ACTION_DIM, ROT6D
from isp.geometry.rotations import matrix_to_rot6d, rot6d_to_matrix
from isp.nn.resnet import ResNet18Backbone
from isp.policies.act_config import ACTConfig
from isp.policies.base import Policy, register_policy
from isp.policies.diffusion_policy import PROPRIO_DIM, proprio_features


def sine_positions_1d(n: int, dim: int) -> torch.Tensor:
    """(n, dim) transformer sinusoid: [sin(i w_k), cos(i w_k)] interleaved, w_k = 10000^(-2k/dim)."""
    position = torch.arange(n, dtype=torch.float64)[:, None]
    freq = torch.exp(-math.log(10000.0) * torch.arange(0, dim, 2, dtype=torch.float64) / dim)
    table = torch.zeros(n, dim, dtype=torch.float64)
    table[:, 0::2] = torch.sin(position * freq)
    table[:, 1::2] = torch.cos(position * freq[: dim // 2])
    return table.float()


def sine_positions_2d(h: int, w: int, dim: int) -> torch.Tensor:
    """(h * w, dim): half the channels encode the row (normalised to [0, 2 pi]), half the column."""
    half = dim // 2
    freq = torch.exp(-math.log(10000.0) * torch.arange(0, half, 2, dtype=torch.float64) / half)
    rows = (torch.arange(h, dtype=torch.float64) + 1) / h * 2 * math.pi
    cols = (torch.arange(w, dtype=torch.float64) + 1) / w * 2 * math.pi

    def encode(x: torch.Tensor) -> torch.Tensor:
        angles = x[:, None] * freq[None]
        return torch.stack([angles.sin(), angles.cos()], -1).flatten(1)  # (n, half)

    grid = torch.cat([encode(rows)[:, None].expand(h, w, half), encode(cols)[None].expand(h, w, half)], -1)
    return grid.reshape(h * w, dim).float()


def _encoder(config: ACTConfig, layers: int) -> nn.TransformerEncoder:
    layer = nn.TransformerEncoderLayer(
        config.hidden_dim, config.nheads, config.dim_feedforward, config.dropout, batch_first=True
    )
    return nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)


@register_policy
class ACTPolicy(Policy):
    """CVAE transformer with action chunking; ``predict_action`` -> (B, n_action_steps, 10)."""

    name = "act"
    config_class = ACTConfig
    config: ACTConfig

    def __init__(self, config: ACTConfig):
        super().__init__(config)
        d, T, H = config.hidden_dim, config.n_obs_steps, config.horizon
        # CVAE encoder (training only)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, d))
        self.vae_action_proj = nn.Linear(ACTION_DIM, d)
        self.vae_proprio_proj = nn.Linear(PROPRIO_DIM, d)
        self.vae_encoder = _encoder(config, config.vae_enc_layers)
        self.vae_latent = nn.Linear(d, 2 * config.latent_dim)
        self.register_buffer("vae_positions", sine_positions_1d(2 + H, d), persistent=False)
        # policy
        self.backbone = ResNet18Backbone(config.resnet_width)
        self.image_proj = nn.Conv2d(self.backbone.out_channels, d, 1)
        _, h, w = self._feature_map_shape()
        self.register_buffer("image_positions", sine_positions_2d(h, w, d), persistent=False)
        self.step_embed = nn.Parameter(torch.zeros(T, 1, d))  # which observation step an image token is from
        self.latent_proj = nn.Linear(config.latent_dim, d)
        self.proprio_proj = nn.Linear(PROPRIO_DIM, d)
        self.token_embed = nn.Parameter(torch.randn(1 + T, d) * 0.02)  # latent and proprio tokens
        self.encoder = _encoder(config, config.enc_layers)
        decoder_layer = nn.TransformerDecoderLayer(
            d, config.nheads, config.dim_feedforward, config.dropout, batch_first=True
        )
        self.decoder = nn.TransformerDecoder(decoder_layer, config.dec_layers, norm=nn.LayerNorm(d))
        self.queries = nn.Parameter(torch.randn(H, d) * 0.02)
        self.action_head = nn.Linear(d, ACTION_DIM)
        self._ensemble: list[tuple[int, torch.Tensor]] = []
        self._ensemble_time = 0

    def _feature_map_shape(self) -> tuple[int, int, int]:
        C, H, W = self.config.image_shape
        with torch.no_grad():
            return tuple(self.backbone(torch.zeros(1, C, H, W)).shape[1:])

    # ----- networks --------------------------------------------------------------------------
    def encode_latent(self, proprio: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Current proprio (B, 11), normalised chunk (B, H, 10) -> mu, logvar (B, latent)."""
        B = action.shape[0]
        tokens = torch.cat(
            [self.cls_token.expand(B, -1, -1), self.vae_proprio_proj(proprio)[:, None], self.vae_action_proj(action)], 1
        )
        out = self.vae_encoder(tokens + self.vae_positions)
        return self.vae_latent(out[:, 0]).chunk(2, dim=-1)

    def decode(self, obs: dict[str, torch.Tensor], z: torch.Tensor) -> torch.Tensor:
        """Normalised obs, z (B, latent) -> normalised chunk (B, H, 10)."""
        image = obs["image"]
        B, T = image.shape[:2]
        features = self.image_proj(self.backbone(image.flatten(0, 1)))  # (B T, d, h, w)
        features = features.flatten(2).transpose(1, 2).unflatten(0, (B, T))  # (B, T, h w, d)
        image_tokens = (features + self.image_positions + self.step_embed).flatten(1, 2)
        extra = (
            torch.cat([self.latent_proj(z)[:, None], self.proprio_proj(proprio_features(obs))], 1) + self.token_embed
        )
        memory = self.encoder(torch.cat([extra, image_tokens], 1))
        out = self.decoder(self.queries.repeat(B, 1, 1), memory)
        return self.action_head(out)

    # ----- the API ---------------------------------------------------------------------------
    def compute_loss(self, batch: dict[str, Any]) -> torch.Tensor:
        """L1 reconstruction of the normalised chunk + kl_weight * KL (world-unit batch)."""
        obs = self.normalize_obs(batch["obs"])
        action = batch["action"]
        shape = (self.config.horizon, ACTION_DIM)
        if action.ndim != 3 or tuple(action.shape[1:]) != shape:
            raise ValueError(f"batch['action']: expected shape (B, {shape[0]}, {shape[1]}), got {tuple(action.shape)}")
        action = self.normalize_action(action.to(obs["eef_pos"].dtype))
        mu, logvar = self.encode_latent(proprio_features(obs)[:, -1], action)
        z = mu + torch.exp(0.5 * logvar) * torch.randn_like(mu)
        pred = self.decode(obs, z)
        l1 = (pred - action).abs().mean()
        kl = (-0.5 * (1 + logvar - mu.square() - logvar.exp())).sum(-1).mean()
        return l1 + self.config.kl_weight * kl

    @torch.no_grad()
    def predict_chunk(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """World-unit obs -> world-unit chunk (B, H, 10) with z = 0 (rotations not yet re-orthonormalised)."""
        obs = self.normalize_obs(obs)
        B = obs["eef_pos"].shape[0]
        z = torch.zeros(B, self.config.latent_dim, dtype=obs["eef_pos"].dtype, device=obs["eef_pos"].device)
        return self.unnormalize_action(self.decode(obs, z))

    @torch.no_grad()
    def predict_action(self, obs: dict[str, torch.Tensor], generator: torch.Generator | None = None) -> torch.Tensor:
        """World-unit obs -> (B, n_action_steps, 10) actions of steps t .. t + n_action_steps - 1.

        Deterministic (z = 0); ``generator`` is accepted for API symmetry with the diffusion
        policies and unused. With ``temporal_ensemble`` the result averages every stored chunk
        that covers those steps.
        """
        start, n = self.config.n_obs_steps - 1, self.config.n_action_steps
        chunk = self.predict_chunk(obs)[:, start:]  # steps t, t + 1, ...
        action = self._ensembled(chunk, n) if self.config.temporal_ensemble else chunk[:, :n]
        return torch.cat(
            [
                action[..., : ROT6D.start],
                matrix_to_rot6d(rot6d_to_matrix(action[..., ROT6D])),
                action[..., ROT6D.stop :],
            ],
            -1,
        )

    def _ensembled(self, chunk: torch.Tensor, n: int) -> torch.Tensor:
        """Store ``chunk`` (B, L, 10) as starting at the current step; average steps now .. now + n - 1."""
        if self._ensemble and self._ensemble[0][1].shape[0] != chunk.shape[0]:
            raise ValueError(
                f"temporal ensembling: batch size changed from {self._ensemble[0][1].shape[0]} to {chunk.shape[0]}; call policy.reset() between episodes"
            )
        now = self._ensemble_time
        self._ensemble.append((now, chunk))
        steps = []
        for s in range(now, now + n):
            covering = [c[:, s - t0] for t0, c in self._ensemble if t0 <= s < t0 + c.shape[1]]
            weights = torch.exp(
                -self.config.ensemble_decay * torch.arange(len(covering), dtype=chunk.dtype, device=chunk.device)
            )
            steps.append(torch.einsum("k,kbd->bd", weights / weights.sum(), torch.stack(covering)))
        self._ensemble_time = now + n
        self._ensemble = [(t0, c) for t0, c in self._ensemble if t0 + c.shape[1] > self._ensemble_time]
        return torch.stack(steps, 1)

    def reset(self) -> None:
        """Forget the stored chunks of temporal ensembling (start of an episode)."""
        self._ensemble = []
        self._ensemble_time = 0
