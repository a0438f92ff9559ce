"""The camera pipeline: raw wrist frames -> the image resolution a policy was trained on.

One object, stored in the checkpoint metadata (``save_pretrained(dir, metadata={"camera": p.to_dict()})``)
and run by both the data pipeline and the policy server, so training and deployment see the
same pixels (no train/serve skew). The steps, in order:

1. centre crop to ``crop`` x ``crop`` pixels (the paper's real robot: 720x720 GoPro -> 480x480);
2. resize to ``resize`` x ``resize`` (-> 224x224) with ``interpolation``:
   ``"area"`` (mean over the source pixels each output pixel covers; antialiased, exact for
   integer factors) or ``"bilinear"`` (antialiased triangle filter when shrinking);
3. round back to uint8.

``CameraPipeline()`` (no crop, no resize) is the identity, used for simulator data (84x84), and
returns its input unchanged. Computation is float32 torch on the CPU whatever device the policy
runs on, so the output is bit-identical wherever the pipeline runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from isp.errors import ConfigError

INTERPOLATIONS = ("area", "bilinear")


@dataclass(frozen=True)
class CameraPipeline:
    """Centre crop then resize of (..., H, W, 3) uint8 frames; ``None`` skips a step."""

    crop: int | None = None
    resize: int | None = None
    interpolation: str = "area"

    def __post_init__(self) -> None:
        for name in ("crop", "resize"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                raise ConfigError(f"camera pipeline: {name!r} must be a positive integer or None, got {value!r}")
        if self.interpolation not in INTERPOLATIONS:
            raise ConfigError(f"camera pipeline: interpolation {self.interpolation!r} is not one of {INTERPOLATIONS}")

    @property
    def is_identity(self) -> bool:
        return self.crop is None and self.resize is None

    def output_size(self, height: int, width: int) -> tuple[int, int]:
        """(h, w) of the output for an (height, width) input."""
        if self.resize is not None:
            return self.resize, self.resize
        if self.crop is not None:
            return self.crop, self.crop
        return height, width

    def check_input(self, shape: tuple[int, ...], what: str = "image") -> None:
        """ValueError naming ``what`` and the shape unless it is (..., H, W, 3) and covers the crop."""
        if len(shape) < 3 or shape[-1] != 3:
            raise ValueError(f"{what}: expected (..., H, W, 3) RGB frames, got shape {tuple(shape)}")
        if self.crop is not None and (shape[-3] < self.crop or shape[-2] < self.crop):
            raise ValueError(
                f"{what}: frame of {shape[-3]}x{shape[-2]} is smaller than the camera crop {self.crop}x{self.crop}"
            )

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        """(..., H, W, 3) uint8 -> (..., h, w, 3) uint8 (see the module docstring)."""
        if not isinstance(frames, np.ndarray) or frames.dtype != np.uint8:
            raise ValueError(
                f"camera pipeline: expected a uint8 numpy array, got {getattr(frames, 'dtype', type(frames).__name__)}"
            )
        self.check_input(frames.shape)
        if self.is_identity:
            return frames
        H, W = frames.shape[-3:-1]
        if self.crop is not None:
            top, left = (H - self.crop) // 2, (W - self.crop) // 2
            frames = frames[..., top : top + self.crop, left : left + self.crop, :]
        if self.resize is None or frames.shape[-3:-1] == (self.resize, self.resize):
            return np.ascontiguousarray(frames)
        lead = frames.shape[:-3]
        h, w = frames.shape[-3:-1]
        x = torch.from_numpy(np.ascontiguousarray(frames)).reshape(-1, h, w, 3).permute(0, 3, 1, 2).float()
        size = (self.resize, self.resize)
        if self.interpolation == "area":
            y = F.interpolate(x, size=size, mode="area")
        else:
            y = F.interpolate(x, size=size, mode="bilinear", align_corners=False, antialias=True)
        y = y.round_().clamp_(0, 255).to(torch.uint8).permute(0, 2, 3, 1)
        return y.reshape(*lead, *size, 3).numpy()

    # ----- serialisation -------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {"crop": self.crop, "resize": self.resize, "interpolation": self.interpolation}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CameraPipeline:
        if not isinstance(data, dict):
            raise ConfigError(f"camera pipeline: expected a dict, got {type(data).__name__}")
        unknown = sorted(set(data) - {"crop", "resize", "interpolation"})
        if unknown:
            raise ConfigError(f"camera pipeline: unknown key(s) {unknown}; known: crop, resize, interpolation")
        return cls(**data)

    @classmethod
    def from_metadata(cls, metadata: dict[str, Any] | None, where: str | None = None) -> CameraPipeline:
        """The pipeline stored under ``metadata["camera"]`` of a checkpoint; identity when absent.
        A bad entry is a ConfigError prefixed by ``where`` (e.g. the checkpoint's config.json)."""
        camera = (metadata or {}).get("camera")
        if camera is None:
            return cls()
        try:
            return cls.from_dict(camera)
        except ConfigError as exc:
            if where is None:
                raise
            raise ConfigError(f"{where}: metadata.camera: {exc}") from None
