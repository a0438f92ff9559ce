"""A dataset opened for decoding (:func:`open_source`): an HDF5 file read here, a LeRobot directory by
:mod:`isp.data.lerobot.source`, both as an :class:`isp.data.episodes.EpisodeSource`; and what a
dataset stores beside its episodes (``env_args``, the LeRobot feature mapping)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from isp.data.config import DataConfig
from isp.data.convention import image_convention
from isp.data.episodes import EpisodeSource, raise_first
from isp.data.reader import open_hdf5, read_demo, scan_file, select_demos


def is_lerobot(path: str | Path) -> bool:
    from isp.data.lerobot.meta import is_lerobot_dir

    return Path(path).is_dir() and is_lerobot_dir(path)


@contextlib.contextmanager
def open_source(config: DataConfig) -> Iterator[EpisodeSource]:
    """The validated episodes ``config`` selects, from an HDF5 file or a LeRobot directory."""
    if is_lerobot(config.path):
        from isp.data.lerobot.source import lerobot_source

        yield lerobot_source(config)
        return
    path = str(config.path)
    with open_hdf5(path) as f:
        names = select_demos(f, path, config.filter_key, config.n_demos)
        layout = scan_file(f, path, names, config.obs_keys, config.action_format)
        raise_first(layout.problems, path)

        def read(i: int) -> dict[str, np.ndarray]:
            values, problems = read_demo(f, layout, names[i], config.obs_keys)
            raise_first(problems, path)
            return values

        convention = image_convention(config.image_convention, layout.env_args, path)
        yield EpisodeSource(
            path, f"obs/{config.obs_keys['image']}", names, layout.lengths, layout.image_hw, convention, read
        )


def dataset_env_args(path: str | Path) -> dict | None:
    """robomimic ``env_args`` of a dataset: the HDF5 attribute, or ``meta/isp.json`` of a LeRobot
    directory written by ``isp export`` (None when there are none)."""
    if is_lerobot(path):
        from isp.data.lerobot.meta import read_meta
        from isp.data.lerobot.reader import read_isp_meta

        return read_isp_meta(read_meta(path)).get("env_args")
    from isp.data.reader import read_env_args

    with open_hdf5(path) as f:
        return read_env_args(f, str(path))


def stored_lerobot_mapping(path: str | Path) -> dict:
    """The DataConfig mapping fields ``isp export`` stored in a LeRobot directory ({} otherwise), so
    that a run's config states the mapping it trained with."""
    if not is_lerobot(path):
        return {}
    from isp.data.lerobot.meta import read_meta
    from isp.data.lerobot.reader import read_isp_meta

    return dict(read_isp_meta(read_meta(path)).get("mapping") or {})
