"""``inspect`` (what a LeRobot directory holds, no mapping needed) and ``check`` (everything the
loader relies on, with a mapping) for ``isp data info|check DIR``."""

from __future__ import annotations

import os

import numpy as np

from isp.data.lerobot.meta import read_meta
from isp.data.lerobot.reader import TableCache, data_columns, read_episode, read_isp_meta, scan, select_episodes
from isp.data.lerobot.source import resolve_mapping
from isp.data.lerobot.video import stream_info
from isp.errors import DatasetError


def inspect(path: str | os.PathLike) -> dict:
    """Describe a LeRobot dataset: version, fps, episodes, frames, features (shape, dtype), video codecs."""
    meta = read_meta(path)
    lengths = [e.length for e in meta.episodes]
    videos = {}
    for key in meta.video_keys:
        first = meta.episodes[0].videos[key].file
        try:
            stream = stream_info(meta.root / first, meta.where(first))
            videos[key] = {
                "codec": stream.codec,
                "height": stream.height,
                "width": stream.width,
                "pix_fmt": stream.pix_fmt,
            }
        except DatasetError as exc:
            videos[key] = {"error": str(exc)}
        videos[key]["files"] = len({e.videos[key].file for e in meta.episodes})
    return {
        "path": str(meta.root),
        "format": f"lerobot {meta.version}",
        "robot_type": meta.robot_type,
        "fps": meta.fps,
        "n_demos": len(meta.episodes),
        "n_steps": int(sum(lengths)),
        "length_min": int(min(lengths)),
        "length_max": int(max(lengths)),
        "length_mean": float(np.mean(lengths)),
        "data_files": len({e.data_file for e in meta.episodes}),
        "features": {k: {"dtype": f.dtype, "shape": list(f.shape), "names": f.names} for k, f in meta.features.items()},
        "videos": videos,
        "splits": meta.splits,
        "stored_mapping": read_isp_meta(meta).get("mapping"),
    }


def check(
    path: str | os.PathLike,
    features: dict[str, str] | None = None,
    rotation: str = "",
    action_rotation: str = "",
    filter_key: str | None = None,
    read_images: bool = True,
) -> list[str]:
    """Every problem the loader would stop at, one line each (empty: usable with this mapping).

    Checks episode numbering, the mapped features (present, numeric, widths), video files (present,
    decodable codec, frame size), and per episode the frame count, frame_index, timestamps against
    fps, NaN/inf, valid orientations and (unless ``read_images=False``) that the video holds every
    frame. Raises DatasetError when the directory cannot be read as LeRobot at all or has no mapping.
    """
    meta = read_meta(path)
    mapping = resolve_mapping(meta, dict(features or {}), rotation, action_rotation)
    episodes = select_episodes(meta, filter_key, None)
    layout = scan(meta, mapping, episodes)
    problems = list(layout.problems)
    if any(p.startswith(meta.where("meta/info.json")) for p in problems):
        return problems  # the mapping does not fit the features: reading values would repeat it per episode
    tables = TableCache(meta, data_columns(mapping))
    for episode in episodes:
        try:
            _, episode_problems = read_episode(layout, tables, episode, with_images=read_images)
        except DatasetError as exc:
            episode_problems = [str(exc)]
        problems.extend(episode_problems)
    return list(dict.fromkeys(problems))  # a broken data file shared by several episodes is reported once
