"""ISP's configs: :class:`IspConfig` (the paper's sizes as defaults, every ablation switch), the
ISP-SO(3) and ISP-SO(2) configs, and the named presets (``tiny``, ``small``, ``cpu``, ``cpu_light``,
``light`` and the paper's ablation rows, :data:`ABLATIONS`). The model is :mod:`isp.policies.isp`.

Each preset's comment says in a sentence why it is what it is; the measurements behind them are in
docs/findings.md ("Why the presets are what they are").
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

from isp.errors import ConfigError
from isp.geometry.groups import symmetry_group
from isp.nn.image_encoder import ENCODER_ACTIVATIONS
from isp.nn.spherical_conv import ACTIVATIONS
from isp.policies.diffusion_config import CPU_OBSERVATION, DiffusionConfig

_TINY: dict[str, Any] = {
    "image_shape": (3, 44, 44),
    "encoder_channels": (2, 2, 2, 2, 2),  # one field per layer is dead (all-zero output) at seed 0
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
    "resnet_width": 8,
}

#: sized to learn on a CPU in minutes: tiny's encoder, wider SO(3) and U-Net channels, and the changes that made
#: small denoisers fit their demos (docs/findings.md, "Why the presets are what they are").
_SMALL: dict[str, Any] = {
    **_TINY,
    "image_shape": (3, 48, 48),
    "sphere_channels": (16, 16, 16),
    "obs_channels": 16,
    "action_channels": 16,
    "down_dims": (16, 32),
    "n_groups": 4,
    "prediction_type": "sample",
    "action_frame": "eef_offset",
    "local_frame_skip": True,
    "n_obs_steps": 2,
    "image_history": False,
}

#: the quick start's policy, the setting that succeeds at CPU scale: small, without the hand's position, a 9x9
#: map at the paper's lmax 6 and a per-field norm in the C8 CNN (docs/findings.md, "Why the presets are what they are").
_CPU: dict[str, Any] = {
    **_SMALL,
    **CPU_OBSERVATION,
    "encoder_pools": 2,
    "sphere_nside": 8,
    "lmax": 6,
    "encoder_field_norm": True,
}

#: the paper's ISP at under a third of its training compute: only the C8 CNN and the U-Net, which hold the FLOPs,
#: are narrower (docs/findings.md, "Why the presets are what they are").
_LIGHT: dict[str, Any] = {
    "encoder_channels": (8, 8, 16, 32, 64),
    "encoder_out_channels": 512,
    "down_dims": (128, 256, 512),
}

#: the ``cpu`` preset at about a third of its training compute, for the CPU study's light row (docs/findings.md,
#: "Why the presets are what they are").
_CPU_LIGHT: dict[str, Any] = {
    **_CPU,
    "lmax": 4,
    "activation_grid_points": 300,
    "sphere_channels": (8, 8, 8),
    "action_channels": 8,
    "down_dims": (8, 16),
}

IMAGE_ENCODERS = ("c8", "resnet")
# the paper's ablation rows as overrides (Table 3 on isp_so3, Appendix G on isp_so2); also presets
ABLATIONS: dict[str, dict[str, Any]] = {
    "no_sphere": {"sphere": False},
    "no_equivariant_encoder": {"image_encoder": "resnet"},
    "no_equivariant_unet": {"equivariant_unet": False},
    "delta": {"rotation_correction": False, "action_frame": "gripper"},
}
_PRESETS: dict[str, dict[str, Any]] = {
    "tiny": _TINY,
    "small": _SMALL,
    "cpu": _CPU,
    "cpu_light": _CPU_LIGHT,
    "light": _LIGHT,
    **ABLATIONS,
}


@dataclasses.dataclass
class IspConfig(DiffusionConfig):
    """ISP sizes; the defaults are the paper's (those of its published simulation code).

    Attributes:
        group: the symmetry group H, "I60" or "C<N>" (cyclic about world z).
        sampling_offsets: number of H-orbits in the sampling set S (|S| = |H| * sampling_offsets).
        lmax: band limit of every spherical and SO(3) signal.
        encoder_channels: regular C8 fields of the CNN's lifting layer and 4 stages.
        encoder_out_channels: invariant CNN channels (= sphere signal channels).
        encoder_pools: 2x poolings of the C8 CNN (3 in the paper: 76 -> 7x7 map; fewer, a finer map).
        encoder_field_norm: a per-field GroupNorm before every ReLU of the C8 CNN (off in the paper;
            see :class:`isp.nn.image_encoder.FieldNorm`).
        encoder_activation: the C8 CNN's pointwise nonlinearity, "relu" (the paper) or "elu" (no
            dead fields or outputs); exactly equivariant either way.
        sphere_nside: HEALPix resolution of the projection hemisphere (8: 400 points).
        projection_sigma: width of the projection's Gaussian initialisation.
        sphere_channels: output channels of the S2 conv and the two SO(3) convs of the image branch.
        proprio_channels: channels of the proprioception embedding.
        obs_channels: channels of the fused observation signal (condition per element and step).
        action_embed_channels, action_channels: the action embedding before / after its SO(3) conv.
        activation: "relu" or "silu", the pointwise SO(3) nonlinearity.
        activation_grid_points: size of the SO(3) activation grid (rounded up to whole H-orbits).
        down_dims, kernel_size, n_groups, step_embed_dim: the ConditionalUnet1D (DiffusionConfig's
            defaults, 256/512/1024, as the paper).

    image_history: False = only the last observation step's image is encoded, and its signal is
        fused with the proprioception of every one of the n_obs_steps (the arm's motion for the
        cost of one image; the paper encodes every step's image).
    local_frame_skip: also hand the U-Net the noisy action in the local frame of every element
        (``[g, s^T p, s^T r0, s^T r1]``, 10 per step) and the condition the proprioception
        (``[q, s^T p_x, s^T R_x e0, s^T R_x e1]``, 11 per observation step): an exact, linear path
        for what the denoiser must pass through (off in the paper; see the module docstring).

    Ablation switches (module docstring; defaults = the full method):
        sphere: False = flat invariant image features instead of projection + spherical convs.
        image_encoder: "c8" (equivariant) or "resnet" (plain ResNet-18 feature map).
        resnet_width: first-stage channels of that ResNet-18 (64 = the standard one).
        equivariant_unet: False = a standard ConditionalUnet1D on the raw 10-D action.
        rotation_correction: False = camera-frame sphere signal and gripper-frame proprioception.
        action_frame: "world" (absolute actions), "eef_offset" (the chunk minus the current pose,
            world axes: H-equivariant too) or "gripper" (the chunk relative to the current gripper
            pose); rotation_correction=False needs "gripper".

    The paper's rows, as ``isp train --policy NAME ... KEY=VALUE`` overrides (or ``make_policy(NAME,
    preset, **overrides)``), or as ``--preset`` one of :data:`ABLATIONS`' names at the paper's sizes
    (a preset is one name: for a tiny trial use ``--preset tiny`` and the overrides):
        Table 3, no Sphere:   --policy isp_so3 policy.sphere=false            (--preset no_sphere)
        Table 3, no EquiEnc:  --policy isp_so3 policy.image_encoder=resnet    (--preset no_equivariant_encoder)
        Table 3, no EquiU:    --policy isp_so3 policy.equivariant_unet=false  (--preset no_equivariant_unet)
        App. G, delta:        --policy isp_so2 policy.rotation_correction=false policy.action_frame=gripper
                              (--preset delta); the training data stay absolute actions.
    """

    presets: ClassVar[dict[str, dict[str, Any]]] = _PRESETS

    group: str = "I60"
    sampling_offsets: int = 1
    lmax: int = 6
    encoder_channels: tuple[int, ...] = (16, 16, 32, 64, 128)
    encoder_out_channels: int = 1024
    encoder_field_norm: bool = False
    encoder_pools: int = 3
    encoder_activation: str = "relu"
    sphere_nside: int = 8
    projection_sigma: float = 0.2
    sphere_channels: tuple[int, ...] = (64, 64, 128)
    proprio_channels: int = 32
    obs_channels: int = 128
    action_embed_channels: int = 16
    action_channels: int = 64
    activation: str = "relu"
    activation_grid_points: int = 2880
    sphere: bool = True
    image_encoder: str = "c8"
    resnet_width: int = 64
    equivariant_unet: bool = True
    rotation_correction: bool = True
    local_frame_skip: bool = False
    image_history: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        try:
            symmetry_group(self.group)
        except ValueError as exc:
            raise ConfigError(f"config key 'group': {exc}") from None
        if self.activation not in ACTIVATIONS:
            raise ConfigError(f"config key 'activation': {self.activation!r} is not one of {', '.join(ACTIVATIONS)}")
        if self.encoder_activation not in ENCODER_ACTIVATIONS:
            raise ConfigError(
                f"config key 'encoder_activation': {self.encoder_activation!r} is not one of "
                f"{', '.join(ENCODER_ACTIVATIONS)}"
            )
        if len(self.sphere_channels) != 3:
            raise ConfigError(f"config key 'sphere_channels': expected 3 channel counts, got {self.sphere_channels}")
        if self.sampling_offsets < 1 or self.lmax < 1:
            raise ConfigError(f"sampling_offsets and lmax must be >= 1, got {self.sampling_offsets} and {self.lmax}")
        if self.horizon % 2 ** (len(self.down_dims) - 1):
            raise ConfigError(
                f"horizon {self.horizon} must be divisible by 2^(len(down_dims) - 1) = {2 ** (len(self.down_dims) - 1)}"
            )
        if self.image_encoder not in IMAGE_ENCODERS:
            raise ConfigError(
                f"config key 'image_encoder': {self.image_encoder!r} is not one of {', '.join(IMAGE_ENCODERS)}"
            )
        if self.local_frame_skip and not self.equivariant_unet:
            raise ConfigError(
                "config key 'local_frame_skip': it feeds the group-shared U-Net; set equivariant_unet=true"
            )
        if not self.rotation_correction and self.action_frame != "gripper":
            raise ConfigError(
                "config key 'rotation_correction': false encodes the observation in the gripper frame, "
                "so the actions must be too (set action_frame=gripper)"
            )

    @property
    def is_equivariant(self) -> bool:
        """Whether the denoiser is H-equivariant in the world frame (no ablation that breaks it)."""
        return self.equivariant_unet and self.rotation_correction and self.action_frame in ("world", "eef_offset")


@dataclasses.dataclass
class IspSO3Config(IspConfig):
    """ISP-SO(3): H = I60, two observation steps."""

    # at lmax 6 (455 SO(3) coefficients) 10 or 12 I60-orbits are rank-deficient, 15 (900 points) are not
    presets: ClassVar[dict[str, dict[str, Any]]] = {**_PRESETS, "cpu": {**_CPU, "activation_grid_points": 900}}
    group: str = "I60"
    n_obs_steps: int = 2


@dataclasses.dataclass
class IspSO2Config(IspConfig):
    """ISP-SO(2): H = C8 about world z, one observation step."""

    presets: ClassVar[dict[str, dict[str, Any]]] = _PRESETS
    group: str = "C8"
    n_obs_steps: int = 1


__all__ = ["ABLATIONS", "IMAGE_ENCODERS", "IspConfig", "IspSO2Config", "IspSO3Config"]
