"""A LeRobot directory opened for decoding (:class:`isp.data.episodes.EpisodeSource`)."""

from __future__ import annotations

import numpy as np

from isp.data.config import DataConfig
from isp.data.convention import image_convention
from isp.data.episodes import EpisodeSource, raise_first
from isp.data.lerobot.mapping import FeatureMapping
from isp.data.lerobot.meta import LeRobotMeta, read_meta
from isp.data.lerobot.reader import (
    TableCache,
    data_columns,
    joint_hint,
    read_episode,
    read_isp_meta,
    scan,
    select_episodes,
)
from isp.errors import ConfigError, DatasetError


def resolve_mapping(meta: LeRobotMeta, features: dict[str, str], rotation: str, action_rotation: str) -> FeatureMapping:
    """The mapping given, or (none given) the one ``isp export`` stored in ``meta/isp.json``."""
    if not features and not rotation and not action_rotation:
        stored = read_isp_meta(meta).get("mapping")
        if not stored:
            raise DatasetError(
                f"{meta.root}: a LeRobot dataset needs a feature mapping: set data.lerobot_features=image=FEATURE,"
                "eef_pos=FEATURE[a:b],eef_rot=...,gripper=...,action=... with data.lerobot_rotation and "
                f"data.lerobot_action_rotation (`isp data info {meta.root}` lists the features: {', '.join(meta.features)})"
                + joint_hint(meta)
            )
        features, rotation, action_rotation = (
            stored["lerobot_features"],
            stored["lerobot_rotation"],
            stored["lerobot_action_rotation"],
        )
    try:
        return FeatureMapping.from_settings(features, rotation, action_rotation)
    except ConfigError as exc:
        raise ConfigError(f"{meta.root}: {exc}") from None


def lerobot_convention(setting: str, meta: LeRobotMeta) -> tuple[str, str]:
    """LeRobot videos are upright unless ``data.image_convention`` or ``meta/isp.json`` says otherwise."""
    env_args = read_isp_meta(meta).get("env_args")
    if setting == "auto" and not env_args:
        return "opencv", "LeRobot video: frames taken as stored (upright)"
    return image_convention(setting, env_args, str(meta.root))


def lerobot_source(config: DataConfig) -> EpisodeSource:
    meta = read_meta(config.path)
    root = str(meta.root)
    mapping = resolve_mapping(meta, config.lerobot_features, config.lerobot_rotation, config.lerobot_action_rotation)
    episodes = select_episodes(meta, config.filter_key, config.n_demos)
    layout = scan(meta, mapping, episodes)
    raise_first(layout.problems, root)
    tables = TableCache(meta, data_columns(mapping))

    def read(i: int) -> dict[str, np.ndarray]:
        values, problems = read_episode(layout, tables, episodes[i])
        raise_first(problems, root)
        return values

    names = [e.name for e in episodes]
    return EpisodeSource(
        root,
        f"features/{mapping.columns['image'].feature}",
        names,
        [e.length for e in episodes],
        layout.image_hw,
        lerobot_convention(config.image_convention, meta),
        read,
    )
