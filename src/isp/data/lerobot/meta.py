"""The metadata of a LeRobot dataset directory: features, fps, episodes and where their frames are.

Format v3.0 (LeRobot >= 0.4)::

    meta/info.json                       codebase_version, fps, features, data_path, video_path, splits
    meta/stats.json, meta/tasks.parquet
    meta/episodes/chunk-*/file-*.parquet one row per episode: episode_index, length,
                                         data/{chunk,file}_index, dataset_{from,to}_index,
                                         videos/<key>/{chunk_index, file_index, from_timestamp, to_timestamp}
    data/chunk-*/file-*.parquet          frames of several episodes (timestamp, frame_index, episode_index, ...)
    videos/<key>/chunk-*/file-*.mp4      the frames of several episodes one after the other

Format v2.1: ``meta/episodes.jsonl`` (episode_index, length) and one parquet file and one MP4 per
episode (``data_path`` / ``video_path`` templates with ``episode_chunk`` and ``episode_index``),
each video starting at time 0.

Problems that stop reading the layout raise a one-line :class:`~isp.errors.DatasetError` naming
the directory and file; episode index gaps are collected in :attr:`LeRobotMeta.problems`.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow.parquet as pq

from isp.errors import DatasetError

INFO = "meta/info.json"
VERSIONS = ("v2.1", "v3.0")
#: per-frame bookkeeping columns LeRobot adds to every dataset
BOOKKEEPING = ("timestamp", "frame_index", "episode_index", "index", "task_index")


def is_lerobot_dir(path: str | os.PathLike) -> bool:
    """A directory with ``meta/info.json``."""
    return (Path(path) / INFO).is_file()


@dataclass(frozen=True)
class Feature:
    """One entry of ``info.json``'s ``features``: per-frame ``shape`` and ``dtype`` ("video" for MP4 streams)."""

    name: str
    dtype: str
    shape: tuple[int, ...]
    names: object = None
    info: dict | None = None

    @property
    def is_video(self) -> bool:
        return self.dtype == "video"


@dataclass(frozen=True)
class VideoSpan:
    """Where one episode's frames of a video feature are: the file and the time of its first frame."""

    file: str  # relative to the dataset root
    from_timestamp: float
    to_timestamp: float | None


@dataclass
class Episode:
    index: int
    length: int
    data_file: str  # relative to the dataset root
    videos: dict[str, VideoSpan]

    @property
    def name(self) -> str:
        return f"episode_{self.index}"


@dataclass
class LeRobotMeta:
    root: Path
    version: str
    fps: float
    features: dict[str, Feature]
    episodes: list[Episode]
    total_frames: int | None
    splits: dict[str, str]
    robot_type: str | None
    problems: list[str] = field(default_factory=list)

    @property
    def video_keys(self) -> list[str]:
        return [k for k, f in self.features.items() if f.is_video]

    def where(self, relative: str) -> str:
        """``<root>/<relative>``, how problems name a file."""
        return f"{self.root}/{relative}"

    def split(self, name: str) -> list[Episode]:
        """Episodes of ``info.json``'s ``splits[name]`` (``"start:stop"`` episode ranges)."""
        if name not in self.splits:
            raise DatasetError(
                f"{self.where(INFO)}: splits/{name}: no such split (splits: {sorted(self.splits) or 'none'})"
            )
        episodes = []
        for part in str(self.splits[name]).split(","):
            start, sep, stop = part.partition(":")
            if not sep or not start.strip().isdigit() or not stop.strip().isdigit():
                raise DatasetError(
                    f"{self.where(INFO)}: splits/{name}: {self.splits[name]!r} is not of the form 'start:stop'"
                )
            wanted = range(int(start), int(stop))
            episodes += [e for e in self.episodes if e.index in wanted]
        if not episodes:
            raise DatasetError(f"{self.where(INFO)}: splits/{name}: {self.splits[name]!r} selects no episode")
        return episodes


def _load_json(root: Path, relative: str) -> object:
    path = root / relative
    if not path.is_file():
        raise DatasetError(f"{root}: {relative}: missing file")
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{root}: {relative}: not valid JSON ({exc})") from None


def _features(root: Path, info: dict) -> dict[str, Feature]:
    raw = info.get("features")
    if not isinstance(raw, dict) or not raw:
        raise DatasetError(f"{root}: {INFO}: 'features' must be a non-empty object")
    out = {}
    for name, spec in raw.items():
        if not isinstance(spec, dict) or "dtype" not in spec or not isinstance(spec.get("shape"), list):
            raise DatasetError(f"{root}: {INFO}: features/{name}: needs 'dtype' and a 'shape' list, got {spec!r}")
        out[name] = Feature(
            name, str(spec["dtype"]), tuple(int(s) for s in spec["shape"]), spec.get("names"), spec.get("info")
        )
    return out


def read_table(root: Path, relative: str, columns: list[str] | None = None):
    """A parquet file as a pyarrow Table (only ``columns`` when given); one-line errors."""
    path = root / relative
    if not path.is_file():
        raise DatasetError(f"{root}: {relative}: missing file")
    try:
        schema = pq.read_schema(path)
        if columns is not None:
            missing = [c for c in columns if c not in schema.names]
            if missing:
                raise DatasetError(f"{root}: {relative}: missing column(s) {missing} (columns: {schema.names})")
        return pq.read_table(path, columns=columns)
    except (OSError, ValueError) as exc:  # pyarrow.ArrowInvalid is a ValueError
        raise DatasetError(f"{root}: {relative}: not a readable parquet file ({str(exc).splitlines()[0]})") from None


def _episodes_v30(root: Path, info: dict, video_keys: list[str]) -> list[Episode]:
    files = sorted((root / "meta/episodes").glob("chunk-*/file-*.parquet"))
    if not files:
        raise DatasetError(f"{root}: meta/episodes: no chunk-*/file-*.parquet files")
    columns = ["episode_index", "length", "data/chunk_index", "data/file_index"]
    for key in video_keys:
        columns += [f"videos/{key}/{c}" for c in ("chunk_index", "file_index", "from_timestamp", "to_timestamp")]
    episodes = []
    for file in files:
        relative = str(file.relative_to(root))
        rows = read_table(root, relative, columns).to_pylist()
        for row in rows:
            data_file = info["data_path"].format(chunk_index=row["data/chunk_index"], file_index=row["data/file_index"])
            videos = {}
            for key in video_keys:
                path = info["video_path"].format(
                    video_key=key,
                    chunk_index=row[f"videos/{key}/chunk_index"],
                    file_index=row[f"videos/{key}/file_index"],
                )
                videos[key] = VideoSpan(
                    path, float(row[f"videos/{key}/from_timestamp"]), float(row[f"videos/{key}/to_timestamp"])
                )
            episodes.append(Episode(int(row["episode_index"]), int(row["length"]), data_file, videos))
    return episodes


def _episodes_v21(root: Path, info: dict, video_keys: list[str]) -> list[Episode]:
    relative = "meta/episodes.jsonl"
    path = root / relative
    if not path.is_file():
        raise DatasetError(f"{root}: {relative}: missing file")
    chunks = int(info.get("chunks_size", 1000))
    episodes = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
            index, length = int(row["episode_index"]), int(row["length"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            raise DatasetError(
                f"{root}: {relative}: line {number}: expected an object with episode_index and length ({exc})"
            ) from None
        fields = {"episode_chunk": index // chunks, "episode_index": index}
        videos = {key: VideoSpan(info["video_path"].format(video_key=key, **fields), 0.0, None) for key in video_keys}
        episodes.append(Episode(index, length, info["data_path"].format(**fields), videos))
    return episodes


def read_meta(path: str | os.PathLike) -> LeRobotMeta:
    """Read ``meta/`` of a LeRobot v3.0 or v2.1 dataset directory."""
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(f"{root}: no such directory" if not root.exists() else f"{root}: not a directory")
    info = _load_json(root, INFO)
    if not isinstance(info, dict):
        raise DatasetError(f"{root}: {INFO}: expected a JSON object")
    version = info.get("codebase_version")
    if version not in VERSIONS:
        raise DatasetError(
            f"{root}: {INFO}: codebase_version {version!r} is not supported (reads {', '.join(VERSIONS)})"
        )
    for key in ("fps", "data_path"):
        if key not in info:
            raise DatasetError(f"{root}: {INFO}: missing key {key!r}")
    fps = info["fps"]
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or fps <= 0:
        raise DatasetError(f"{root}: {INFO}: fps must be a positive number, got {fps!r}")
    features = _features(root, info)
    video_keys = [k for k, f in features.items() if f.is_video]
    if video_keys and not info.get("video_path"):
        raise DatasetError(f"{root}: {INFO}: features {video_keys} are videos but 'video_path' is not set")
    try:
        episodes = (_episodes_v30 if version == "v3.0" else _episodes_v21)(root, info, video_keys)
    except (KeyError, IndexError) as exc:
        raise DatasetError(
            f"{root}: {INFO}: data_path/video_path template needs {exc} ({info['data_path']!r})"
        ) from None
    if not episodes:
        raise DatasetError(f"{root}: the dataset holds no episodes")
    episodes.sort(key=lambda e: e.index)
    meta = LeRobotMeta(
        root,
        version,
        float(fps),
        features,
        episodes,
        info.get("total_frames"),
        dict(info.get("splits") or {}),
        info.get("robot_type"),
    )
    indices = [e.index for e in episodes]
    expected = list(range(len(episodes)))
    if indices != expected:
        duplicates = sorted({i for i in indices if indices.count(i) > 1})
        gaps = sorted(set(range(max(indices) + 1)) - set(indices))
        what = f"duplicate episode_index {duplicates}" if duplicates else f"episode index gap: {gaps[:5]} missing"
        meta.problems.append(
            f"{root}: meta/episodes: {what} (episodes must be numbered 0..{len(episodes) - 1}; {len(episodes)} episodes)"
        )
    return meta
