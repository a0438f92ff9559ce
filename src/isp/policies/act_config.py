"""ACT's config, :class:`ACTConfig` (the ACT paper's sizes as defaults), and its ``tiny`` preset. The
model is :mod:`isp.policies.act`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

from isp.errors import ConfigError
from isp.policies.config import PolicyConfig


@dataclasses.dataclass
class ACTConfig(PolicyConfig):
    """ACT sizes (defaults: the ACT paper; horizon/steps as in EquiDiff's MimicGen ACT runs).

    Attributes:
        hidden_dim, nheads, dim_feedforward, dropout: transformer width, heads, MLP size, dropout.
        enc_layers, dec_layers: layers of the policy's transformer encoder and decoder.
        vae_enc_layers: layers of the CVAE encoder (training only).
        latent_dim: size of the style variable z.
        kl_weight: beta of the KL term.
        resnet_width: channels of the first ResNet-18 stage.
        temporal_ensemble: average overlapping chunks at inference (then call ``reset()`` per episode).
        ensemble_decay: m in the weights exp(-m i).
    """

    presets: ClassVar[dict[str, dict[str, Any]]] = {
        "tiny": {
            "hidden_dim": 32,
            "nheads": 2,
            "dim_feedforward": 64,
            "enc_layers": 1,
            "dec_layers": 1,
            "vae_enc_layers": 1,
            "latent_dim": 8,
            "resnet_width": 8,
        },
    }

    n_obs_steps: int = 1
    horizon: int = 10
    n_action_steps: int = 10
    hidden_dim: int = 512
    nheads: int = 8
    dim_feedforward: int = 3200
    dropout: float = 0.1
    enc_layers: int = 4
    dec_layers: int = 7
    vae_enc_layers: int = 4
    latent_dim: int = 32
    kl_weight: float = 10.0
    resnet_width: int = 64
    temporal_ensemble: bool = False
    ensemble_decay: float = 0.01

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.hidden_dim % self.nheads:
            raise ConfigError(f"hidden_dim ({self.hidden_dim}) must be divisible by nheads ({self.nheads})")
        if self.hidden_dim % 4:
            raise ConfigError(f"hidden_dim ({self.hidden_dim}) must be divisible by 4 (2-D sine positions)")
        if self.n_obs_steps - 1 + self.n_action_steps > self.horizon:
            raise ConfigError(
                f"n_obs_steps - 1 + n_action_steps ({self.n_obs_steps - 1 + self.n_action_steps}) must be <= horizon ({self.horizon})"
            )
