"""The shape in which a dataset is decoded, for robomimic HDF5 files and LeRobot directories alike:
:class:`EpisodeSource` (episodes' names and lengths, image size and convention, a reader of one
episode). A bottom module: :mod:`isp.data.source` (HDF5) and :mod:`isp.data.lerobot.source` both
build it, without importing each other."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from isp.errors import DatasetError


@dataclass
class EpisodeSource:
    """``read(i)`` -> values of episode ``i`` (float ``eef_pos``, ``eef_quat``, ``gripper_qpos``,
    ``action`` (L, 10) and ``image`` (L, H, W, 3) uint8 as stored), raising its first problem."""

    path: str
    image_key: str  # where the images are, for messages
    names: list[str]
    lengths: list[int]
    image_hw: tuple[int, int]
    convention: tuple[str, str]  # ("opencv" | "opengl", why)
    read: Callable[[int], dict[str, np.ndarray]]


def raise_first(problems: list[str], path: str) -> None:
    if problems:
        more = f" [and {len(problems) - 1} more problem(s): run `isp data check {path}`]" if len(problems) > 1 else ""
        raise DatasetError(problems[0] + more)
