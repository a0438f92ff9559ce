"""The policy API every method implements, the registry behind ``make_policy``, and checkpoints.

A policy is a ``torch.nn.Module`` with

* ``compute_loss(batch) -> scalar``: ``batch = {"obs": obs, "action": (B, horizon, 10)}`` in world
  units (the policy normalises internally);
* ``predict_action(obs) -> (B, n_action_steps, 10)`` absolute world-frame actions;
* ``symmetry_group() -> (|H|, 3, 3)``: the rotations the policy is exactly equivariant to
  (just the identity for a policy that claims none);
* ``save_pretrained(dir)`` / :func:`load_policy`: ``model.safetensors`` + ``config.json``, no pickle.

Observation dict (world units): ``image`` (B, T, 3, H, W) float in [0, 1] (uint8 accepted),
``eef_pos`` (B, T, 3), ``eef_quat`` (B, T, 4) xyzw, ``gripper_qpos`` (B, T, 2), T = n_obs_steps.

Time alignment (as in Diffusion Policy): a training sample is the window of ``horizon`` steps
``t - T + 1, ..., t - T + horizon``; the observations are its first T steps (the current step t
last) and the actions all ``horizon`` steps. ``predict_action`` returns the actions of steps
``t, ..., t + n_action_steps - 1``, i.e. ``actions[:, T - 1 : T - 1 + n_action_steps]``.
"""

from __future__ import annotations

import importlib
import json
import os
from pathlib import Path
from typing import Any, ClassVar

import safetensors.torch
import torch
from torch import nn

from isp.atomic import atomic_directory, read_json
from isp.errors import CheckpointError, ConfigError
from isp.geometry.normalization import (
    PositionNormalizer,
    normalize_action,
    normalize_observation,
    unnormalize_action,
)
from isp.policies.config import PolicyConfig, build_config, config_from_dict

CHECKPOINT_FORMAT = 1
CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"

OBS_KEYS: dict[str, tuple[int, ...]] = {"eef_pos": (3,), "eef_quat": (4,), "gripper_qpos": (2,)}

# name -> module that registers it; imported on first use so `import isp` stays light.
_POLICY_MODULES: dict[str, str] = {
    "isp_so3": "isp.policies.isp",
    "isp_so2": "isp.policies.isp",
    "diffusion_policy": "isp.policies.diffusion_policy",
    "equidiff": "isp.policies.equidiff",
    "act": "isp.policies.act",
}
_REGISTRY: dict[str, type[Policy]] = {}


def register_policy(cls: type[Policy]) -> type[Policy]:
    """Class decorator: make ``cls`` reachable as ``make_policy(cls.name)``."""
    _REGISTRY[cls.name] = cls
    return cls


def policy_names() -> list[str]:
    return sorted(_POLICY_MODULES)


def policy_class(name: str) -> type[Policy]:
    if name not in _REGISTRY:
        if name not in _POLICY_MODULES:
            raise ConfigError(f"unknown policy {name!r}; known policies: {', '.join(policy_names())}")
        importlib.import_module(_POLICY_MODULES[name])
        if name not in _REGISTRY:
            raise ConfigError(
                f"policy {name!r} is not available yet (module {_POLICY_MODULES[name]} did not register it)"
            )
    return _REGISTRY[name]


def make_policy(name: str, preset: str | None = None, **overrides: Any) -> Policy:
    """Build policy ``name`` at the paper's sizes (``preset=None``) or a named preset, with overrides."""
    cls = policy_class(name)
    return cls(build_config(cls.config_class, preset, **overrides))


class Policy(nn.Module):
    """Base class: holds the config and the position normaliser, and does checkpoint I/O."""

    name: ClassVar[str]
    config_class: ClassVar[type[PolicyConfig]]

    def __init__(self, config: PolicyConfig):
        super().__init__()
        self.config = config
        self.register_buffer("normalizer_center", torch.tensor(config.workspace_center, dtype=torch.float32))
        self.register_buffer("normalizer_scale", torch.tensor(1.0, dtype=torch.float32))

    # ----- normalisation -------------------------------------------------------------------
    def set_normalizer(self, normalizer: PositionNormalizer) -> None:
        """Install the normaliser fitted by the data pipeline (kept in the checkpoint)."""
        self.normalizer_center.copy_(torch.tensor(normalizer.center))
        self.normalizer_scale.fill_(float(normalizer.scale))

    @property
    def normalizer(self) -> PositionNormalizer:
        return PositionNormalizer(tuple(self.normalizer_center.tolist()), float(self.normalizer_scale))

    def normalize_obs(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Checked, float, normalised copy of a world-unit observation dict."""
        obs = self.check_obs(obs)
        return normalize_observation(obs, self.normalizer_center, self.normalizer_scale)

    def normalize_action(self, action: torch.Tensor) -> torch.Tensor:
        return normalize_action(action, self.normalizer_center, self.normalizer_scale)

    def unnormalize_action(self, action: torch.Tensor) -> torch.Tensor:
        return unnormalize_action(action, self.normalizer_center, self.normalizer_scale)

    def check_obs(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Validate keys and shapes (ValueError naming key and shape); crop and scale images.

        Images larger than ``config.image_shape`` are cropped to it: a random crop per sample
        (the same for all T frames) in training mode, the centre crop in eval mode. uint8 images
        are scaled to [0, 1].
        """
        T = self.config.n_obs_steps
        missing = [k for k in ("image", *OBS_KEYS) if k not in obs]
        if missing:
            raise ValueError(f"observation is missing key(s) {missing}; got {sorted(obs)}")
        image = obs["image"]
        C, H, W = self.config.image_shape
        if image.ndim != 5 or tuple(image.shape[1:3]) != (T, C) or image.shape[3] < H or image.shape[4] < W:
            raise ValueError(
                f"observation 'image': expected shape (B, {T}, {C}, >={H}, >={W}) "
                f"(larger images are cropped to {H}x{W}), got {tuple(image.shape)}"
            )
        B = image.shape[0]
        for key, tail in OBS_KEYS.items():
            if tuple(obs[key].shape) != (B, T, *tail):
                raise ValueError(
                    f"observation {key!r}: expected shape ({B}, {T}, {', '.join(map(str, tail))}), got {tuple(obs[key].shape)}"
                )
        out = dict(obs)
        dtype = self.normalizer_scale.dtype
        image = crop_images(image, (H, W), random=self.training)
        out["image"] = image.to(dtype) / 255.0 if image.dtype == torch.uint8 else image.to(dtype)
        for key in OBS_KEYS:
            out[key] = obs[key].to(dtype)
        return out

    # ----- the API -------------------------------------------------------------------------
    def compute_loss(self, batch: dict[str, Any]) -> torch.Tensor:
        raise NotImplementedError

    @torch.no_grad()
    def predict_action(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        raise NotImplementedError

    def symmetry_group(self) -> torch.Tensor:
        """(|H|, 3, 3) rotations of the group the policy is exactly equivariant to (identity only here)."""
        return torch.eye(3, dtype=torch.float64)[None]

    def reset(self) -> None:
        """Clear any per-episode state (temporal ensembling, history); stateless policies do nothing."""

    # ----- checkpoints ---------------------------------------------------------------------
    def save_pretrained(self, directory: str | os.PathLike, metadata: dict[str, Any] | None = None) -> Path:
        """Write ``config.json`` and ``model.safetensors`` into ``directory`` atomically.

        ``metadata`` (JSON-serialisable) is stored beside the config, e.g. the training step or
        the image pipeline; :func:`read_checkpoint` returns it.
        """
        directory = Path(directory)
        payload = {
            "format": CHECKPOINT_FORMAT,
            "policy": self.name,
            "config": self.config.to_dict(),
            "metadata": metadata or {},
        }
        with atomic_directory(directory) as tmp:
            state = {k: v.detach().contiguous().cpu() for k, v in self.state_dict().items()}
            safetensors.torch.save_file(_dedupe_shared(state), str(tmp / WEIGHTS_FILE), metadata={"policy": self.name})
            (tmp / CONFIG_FILE).write_text(json.dumps(payload, indent=2, sort_keys=True))
        return directory


def crop_images(image: torch.Tensor, size: tuple[int, int], random: bool) -> torch.Tensor:
    """(B, T, C, H, W) -> (B, T, C, h, w): centre crop, or one uniform random crop per sample."""
    B, _, _, H, W = image.shape
    h, w = size
    if (H, W) == (h, w):
        return image
    if not random:
        top, left = (H - h) // 2, (W - w) // 2
        return image[..., top : top + h, left : left + w]
    top = torch.randint(0, H - h + 1, (B,), device=image.device)
    left = torch.randint(0, W - w + 1, (B,), device=image.device)
    rows = (top[:, None] + torch.arange(h, device=image.device))[:, :, None]  # (B, h, 1)
    cols = (left[:, None] + torch.arange(w, device=image.device))[:, None, :]  # (B, 1, w)
    batch = torch.arange(B, device=image.device)[:, None, None]
    # advanced indexing on dims 0, 3, 4 -> (B, h, w, T, C)
    return image.permute(0, 3, 4, 1, 2)[batch, rows, cols].permute(0, 3, 4, 1, 2)


def _dedupe_shared(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """safetensors refuses tensors that share storage: store clones (weights are tied again on load)."""
    seen: set[int] = set()
    out = {}
    for key, value in state.items():
        ptr = value.untyped_storage().data_ptr()
        out[key] = value.clone() if ptr in seen else value
        seen.add(ptr)
    return out


def read_checkpoint(directory: str | os.PathLike) -> dict[str, Any]:
    """The parsed ``config.json`` of a checkpoint directory (policy name, config, metadata)."""
    directory = Path(directory)
    path = directory / CONFIG_FILE
    if not directory.is_dir():
        raise CheckpointError(f"{directory}: not a checkpoint directory (it does not exist or is not a folder)")
    if not path.is_file():
        raise CheckpointError(f"{directory}: missing {CONFIG_FILE}; is this a checkpoint written by save_pretrained?")
    payload = read_json(path, CheckpointError)
    for key in ("format", "policy", "config"):
        if key not in payload:
            raise CheckpointError(f"{path}: missing key {key!r}")
    if payload["format"] != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"{path}: checkpoint format {payload['format']!r}, this version reads {CHECKPOINT_FORMAT}"
        )
    return payload


def load_policy(directory: str | os.PathLike, expected_policy: str | None = None, map_location: str = "cpu") -> Policy:
    """Rebuild a policy from ``save_pretrained`` output; ``expected_policy`` guards against a mix-up."""
    directory = Path(directory)
    payload = read_checkpoint(directory)
    name = payload["policy"]
    if expected_policy is not None and name != expected_policy:
        raise CheckpointError(f"{directory}: holds a {name!r} policy, expected {expected_policy!r}")
    try:
        cls = policy_class(name)
        config = config_from_dict(cls.config_class, payload["config"])
    except ConfigError as exc:
        raise CheckpointError(f"{directory / CONFIG_FILE}: {exc}") from None
    policy = cls(config)
    weights = directory / WEIGHTS_FILE
    if not weights.is_file():
        raise CheckpointError(f"{directory}: missing {WEIGHTS_FILE}")
    try:
        state = safetensors.torch.load_file(str(weights), device=map_location)
    except Exception as exc:  # safetensors raises several types for truncated/garbled files
        raise CheckpointError(f"{weights}: corrupted weights file ({exc})") from None
    expected = policy.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise CheckpointError(
            f"{weights}: weights do not match a {name!r} policy with this config "
            f"(missing {missing[:5]}{'...' if len(missing) > 5 else ''}, unexpected {unexpected[:5]}{'...' if len(unexpected) > 5 else ''})"
        )
    for key, value in state.items():
        if tuple(value.shape) != tuple(expected[key].shape):
            raise CheckpointError(
                f"{weights}: tensor {key!r} has shape {tuple(value.shape)}, expected {tuple(expected[key].shape)}"
            )
    policy.load_state_dict(state)
    policy.eval()
    return policy
