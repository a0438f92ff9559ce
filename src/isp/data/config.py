"""The data pipeline's settings: which file, which demos, which keys, how to cut and augment sequences."""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from isp.data.camera import CameraPipeline
from isp.errors import ConfigError

if TYPE_CHECKING:
    from isp.data.lerobot.mapping import FeatureMapping

#: our observation key -> robomimic key (robosuite naming)
DEFAULT_OBS_KEYS: dict[str, str] = {
    "image": "robot0_eye_in_hand_image",
    "eef_pos": "robot0_eef_pos",
    "eef_quat": "robot0_eef_quat",
    "gripper_qpos": "robot0_gripper_qpos",
}

ACTION_FORMATS = ("auto", "absolute")
IMAGE_CONVENTIONS = ("auto", "opencv", "opengl")


@dataclass
class DataConfig:
    """Settings of :func:`isp.data.build_datasets`.

    Args:
        path: robomimic HDF5 file, or LeRobot dataset directory (v3.0 or v2.1, ``meta/info.json``).
        n_demos: use the first ``n_demos`` demos in demo order (``demo_0, demo_1, ...``, after the
            mask if any); ``None`` = all.
        filter_key: name of a robomimic mask (``mask/<filter_key>``) that selects the demos.
        obs_keys: our key -> key under ``data/demo_N/obs`` (``image``, ``eef_pos``, ``eef_quat``,
            ``gripper_qpos``).
        n_obs_steps: observation history T.
        horizon: length of the action chunk of a sample.
        n_action_steps: actions executed per prediction; sets the default ``pad_after``.
        pad_after: how many steps a window may run past the last step (edge padded);
            ``None`` = ``n_action_steps - 1``. Windows may start ``n_obs_steps - 1`` steps before
            the first step.
        val_fraction: fraction of the episodes held out for validation (split by episode).
        split_seed: seed of the episode split.
        rotation_augmentation: rotate eef pose and actions about world z through
            ``workspace_center`` by a random angle (image untouched), training set only.
        rotation_max_tries: angles drawn per sample before it is kept unrotated (counted).
        color_jitter: random brightness/contrast/saturation per sample (same for its T frames).
        jitter_brightness, jitter_contrast, jitter_saturation: jitter amplitudes (factor
            drawn from ``U(1 - a, 1 + a)``).
        workspace_center: centre of the position normaliser and of the augmentation rotations (m).
        cache_dir: where to keep a memory-mapped decoded cache; ``None`` = decode into memory.
        action_format: ``"auto"`` reads absolute/delta from ``env_args``; ``"absolute"`` asserts
            that 7-D actions are absolute for files that do not say (e.g. real-robot recordings).
        camera_crop, camera_resize, camera_interpolation: the camera pipeline
            (:class:`isp.data.camera.CameraPipeline`: centre crop, then resize) applied to every image
            when it is decoded; training stores it in the checkpoints, and ``isp serve`` and the
            evaluation runner apply it to raw frames, so training and deployment see the same pixels.
        image_convention: ``"auto"`` (see :func:`isp.data.convention.image_convention`: robosuite
            files that do not state otherwise are upside down), ``"opencv"`` (stored upright) or
            ``"opengl"`` (stored upside down: flipped vertically when decoded).
        seed: base seed of the augmentation randomness (``make_dataloader`` replaces it by its own).
        lerobot_features: for a LeRobot dataset, our input -> feature or column range
            (``image``, ``eef_pos``, ``eef_rot``, ``gripper``, ``action``; see
            :mod:`isp.data.lerobot.mapping`); empty = the mapping ``isp export`` stored in the dataset.
        lerobot_rotation, lerobot_action_rotation: orientation format of ``eef_rot`` and of the
            action's orientation (``quat_xyzw``, ``quat_wxyz``, ``rotvec``, ``rot6d``,
            ``rot6d_rows``, ``matrix``, ``euler_<seq>``); stated, never guessed.
    """

    path: str | os.PathLike = ""
    n_demos: int | None = None
    filter_key: str | None = None
    obs_keys: dict[str, str] = field(default_factory=lambda: dict(DEFAULT_OBS_KEYS))
    n_obs_steps: int = 2
    horizon: int = 16
    n_action_steps: int = 8
    pad_after: int | None = None
    val_fraction: float = 0.0
    split_seed: int = 0
    rotation_augmentation: bool = False
    rotation_max_tries: int = 32
    color_jitter: bool = False
    jitter_brightness: float = 0.3
    jitter_contrast: float = 0.3
    jitter_saturation: float = 0.3
    workspace_center: tuple[float, float, float] = (0.0, 0.0, 0.8)
    cache_dir: str | os.PathLike | None = None
    action_format: str = "auto"
    image_convention: str = "auto"
    camera_crop: int | None = None
    camera_resize: int | None = None
    camera_interpolation: str = "area"
    seed: int = 0
    lerobot_features: dict[str, str] = field(default_factory=dict)
    lerobot_rotation: str = ""
    lerobot_action_rotation: str = ""

    def __post_init__(self) -> None:
        missing = sorted(set(DEFAULT_OBS_KEYS) - set(self.obs_keys))
        unknown = sorted(set(self.obs_keys) - set(DEFAULT_OBS_KEYS))
        if missing or unknown:
            raise ConfigError(
                f"DataConfig.obs_keys must map exactly {sorted(DEFAULT_OBS_KEYS)}; missing {missing}, unknown {unknown}"
            )
        if self.n_demos is not None and self.n_demos < 1:
            raise ConfigError(f"DataConfig.n_demos must be >= 1 or None, got {self.n_demos}")
        if self.n_obs_steps < 1 or self.horizon < self.n_obs_steps:
            raise ConfigError(
                f"DataConfig needs 1 <= n_obs_steps <= horizon, got n_obs_steps={self.n_obs_steps}, horizon={self.horizon}"
            )
        if not 1 <= self.n_action_steps <= self.horizon:
            raise ConfigError(
                f"DataConfig needs 1 <= n_action_steps <= horizon, got {self.n_action_steps} (horizon {self.horizon})"
            )
        if self.pad_after is not None and self.pad_after < 0:
            raise ConfigError(f"DataConfig.pad_after must be >= 0 or None, got {self.pad_after}")
        if self.resolved_pad_after > self.horizon - self.n_obs_steps:
            raise ConfigError(
                f"DataConfig.pad_after ({self.resolved_pad_after}) must be <= horizon - n_obs_steps "
                f"({self.horizon - self.n_obs_steps}) so that the current observation is a real step"
            )
        if not 0.0 <= self.val_fraction < 1.0:
            raise ConfigError(f"DataConfig.val_fraction must be in [0, 1), got {self.val_fraction}")
        if self.rotation_max_tries < 1:
            raise ConfigError(f"DataConfig.rotation_max_tries must be >= 1, got {self.rotation_max_tries}")
        if len(tuple(self.workspace_center)) != 3:
            raise ConfigError(f"DataConfig.workspace_center must have 3 entries, got {self.workspace_center!r}")
        self.workspace_center = tuple(float(v) for v in self.workspace_center)
        if self.action_format not in ACTION_FORMATS:
            raise ConfigError(f"DataConfig.action_format must be one of {ACTION_FORMATS}, got {self.action_format!r}")
        if self.image_convention not in IMAGE_CONVENTIONS:
            raise ConfigError(
                f"DataConfig.image_convention must be one of {IMAGE_CONVENTIONS}, got {self.image_convention!r}"
            )
        _ = self.camera  # validates the camera pipeline's fields
        if self.lerobot_features or self.lerobot_rotation or self.lerobot_action_rotation:
            _ = self.lerobot_mapping  # validates the LeRobot feature mapping
        for name in ("jitter_brightness", "jitter_contrast", "jitter_saturation"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ConfigError(f"DataConfig.{name} must be in [0, 1), got {getattr(self, name)}")

    @property
    def camera(self) -> CameraPipeline:
        return CameraPipeline(crop=self.camera_crop, resize=self.camera_resize, interpolation=self.camera_interpolation)

    @property
    def lerobot_mapping(self) -> FeatureMapping:
        from isp.data.lerobot.mapping import FeatureMapping

        return FeatureMapping.from_settings(self.lerobot_features, self.lerobot_rotation, self.lerobot_action_rotation)

    @property
    def resolved_pad_after(self) -> int:
        return self.n_action_steps - 1 if self.pad_after is None else self.pad_after

    @property
    def pad_before(self) -> int:
        return self.n_obs_steps - 1

    def replace(self, **changes) -> DataConfig:
        return dataclasses.replace(self, **changes)
