"""LeRobot episodes -> ISP's per-episode arrays, with every problem as one line.

:func:`scan` checks the structure (mapped features exist with the right dtype and width, video
streams decodable and of the feature's size); :func:`read_episode` reads one episode's values in
ISP's convention (float64 ``eef_pos`` (L, 3), ``eef_quat`` (L, 4) xyzw, ``gripper_qpos`` (L, 2),
``action`` (L, 10) = [pos, R[:, 0], R[:, 1], gripper], and ``image`` (L, H, W, 3) uint8) and
checks them (frame_index / timestamps against fps, NaN, orientations, video length). Problems read
``<dataset>/<file>: episode <i>/<feature>: <what> (shape ...)``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from isp.data.lerobot.mapping import FeatureMapping, rotation_problem, rotation_to_matrix
from isp.data.lerobot.meta import Episode, Feature, LeRobotMeta, read_table
from isp.data.lerobot.video import decodable, decode_span, stream_info
from isp.errors import DatasetError
from isp.geometry.rotations import matrix_to_quat, matrix_to_rot6d

#: ISP's own file beside LeRobot's metadata in exported datasets: env_args and the feature mapping
ISP_META = "meta/isp.json"
ROTATION_TOLERANCE = 1e-3
#: LeRobot's own tolerance between a frame's timestamp and frame_index / fps
TIMESTAMP_TOLERANCE_S = 1e-4
NUMERIC = ("float16", "float32", "float64", "int8", "int16", "int32", "int64", "uint8", "uint16", "uint32", "bool")
JOINT_WORDS = ("joint", "shoulder", "elbow", "wrist_flex", "wrist_roll", "waist", "forearm")


def read_isp_meta(meta: LeRobotMeta) -> dict:
    """``meta/isp.json`` of a dataset written by ``isp export`` ({} for other datasets)."""
    path = meta.root / ISP_META
    if not path.is_file():
        return {}
    try:
        value = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{meta.where(ISP_META)}: not valid JSON ({exc})") from None
    if not isinstance(value, dict):
        raise DatasetError(f"{meta.where(ISP_META)}: expected a JSON object")
    return value


def select_episodes(meta: LeRobotMeta, filter_key: str | None, n_demos: int | None) -> list[Episode]:
    """The split ``filter_key`` of ``info.json`` (or all episodes), then the first ``n_demos``."""
    episodes = meta.split(filter_key) if filter_key is not None else list(meta.episodes)
    if n_demos is not None:
        if n_demos > len(episodes):
            where = f"splits/{filter_key}" if filter_key else "the dataset"
            raise DatasetError(
                f"{meta.root}: asked for the first {n_demos} episodes but {where} has only {len(episodes)}"
            )
        episodes = episodes[:n_demos]
    return episodes


def _names_text(feature: Feature) -> list[str]:
    names = feature.names
    if isinstance(names, dict):  # older datasets: {"motors": [...]}
        names = [n for value in names.values() for n in (value if isinstance(value, list) else [value])]
    return [str(n) for n in names] if isinstance(names, list) else []


def _is_joints(feature: Feature) -> bool:
    names = [n.lower() for n in _names_text(feature)]
    return bool(names) and all(any(w in n for w in (*JOINT_WORDS, "gripper")) for n in names)


def joint_hint(meta: LeRobotMeta) -> str:
    """A sentence for datasets whose observation vectors all name joints ('' otherwise)."""
    vectors = [f for f in meta.features.values() if f.name.startswith("observation") and not f.is_video]
    joints = [f for f in vectors if _is_joints(f)]
    if not joints or len(joints) < len(vectors):
        return ""
    names = ", ".join(_names_text(joints[0])[:4])
    return (
        f"; {joints[0].name} holds joint positions ({names}, ...): ISP needs end-effector poses (position and orientation "
        "in one fixed world frame), so compute them with the robot's forward kinematics and store them as features"
    )


@dataclass
class Layout:
    """What reading needs: the dataset, the mapping, the selected episodes and the image size."""

    meta: LeRobotMeta
    mapping: FeatureMapping
    episodes: list[Episode]
    image_hw: tuple[int, int] | None = None  # None: no usable image feature
    videos_ok: bool = True  # every video file opened, is decodable and of the feature's size
    problems: list[str] = field(default_factory=list)


def scan(meta: LeRobotMeta, mapping: FeatureMapping, episodes: list[Episode]) -> Layout:
    """Structure problems of the mapped features and the episodes' video files (no frame values read)."""
    layout = Layout(meta, mapping, episodes, problems=list(meta.problems))
    problems = layout.problems
    info = meta.where("meta/info.json")
    for ours, column in mapping.columns.items():
        feature = meta.features.get(column.feature)
        if feature is None:
            known = ", ".join(meta.features)
            problems.append(
                f"{info}: features/{column.feature}: missing feature (our '{ours}'; features: {known}){joint_hint(meta)}"
            )
            continue
        if ours == "image":
            if not feature.is_video or len(feature.shape) != 3 or feature.shape[2] != 3:
                problems.append(
                    f"{info}: features/{column.feature}: our 'image' needs a video feature of shape (H, W, 3), got {feature.dtype} {feature.shape}"
                )
            else:
                layout.image_hw = (feature.shape[0], feature.shape[1])
            continue
        if feature.dtype not in NUMERIC or len(feature.shape) != 1:
            problems.append(
                f"{info}: features/{column.feature}: our '{ours}' needs a numeric vector feature, got {feature.dtype} of shape {feature.shape}"
            )
            continue
        width = column.width(feature.shape)
        allowed = mapping.expected_width(ours)
        if width not in allowed:
            what = f"{' or '.join(map(str, allowed))} columns"
            if ours == "eef_rot":
                what += f" ({mapping.rotation})"
            elif ours == "action":
                what += f" ([position 3, {mapping.action_rotation}, gripper 1])"
            problems.append(
                f"{info}: features/{column}: our '{ours}' needs {what}, got {width} of shape {feature.shape}"
            )
    if layout.image_hw is not None:
        _scan_videos(layout, mapping.columns["image"].feature)
    return layout


def _scan_videos(layout: Layout, key: str) -> None:
    """Every video file of the episodes: present, decodable, of the feature's frame size."""
    meta = layout.meta
    before = len(layout.problems)
    for file in dict.fromkeys(e.videos[key].file for e in layout.episodes):
        where = meta.where(file)
        stated = (meta.features[key].info or {}).get("video.codec")
        try:
            stream = stream_info(meta.root / file, where)
        except DatasetError as exc:
            layout.problems.append(f"{exc} (feature {key}; info.json states video.codec {stated!r})")
            continue
        if not decodable(stream.codec):
            layout.problems.append(
                f"{where}: unknown codec {stream.codec!r}: this PyAV build has no decoder for it (feature {key})"
            )
        elif (stream.height, stream.width) != layout.image_hw:
            layout.problems.append(
                f"{where}: frames of {stream.height}x{stream.width}, but features/{key} has shape {meta.features[key].shape}"
            )
    layout.videos_ok = len(layout.problems) == before


class TableCache:
    """The parquet data file last read (episodes are read in order, several per file)."""

    def __init__(self, meta: LeRobotMeta, columns: list[str]):
        self.meta, self.columns = meta, columns
        self.file: str | None = None
        self.table: pa.Table | None = None
        self.episode_index: np.ndarray | None = None

    def rows(self, episode: Episode) -> tuple[pa.Table, np.ndarray]:
        """(the episode's data table, the positions of its rows in it)."""
        if episode.data_file != self.file:
            self.table = read_table(self.meta.root, episode.data_file, self.columns)
            self.episode_index = self.table.column("episode_index").to_numpy()
            self.file = episode.data_file
        return self.table, np.flatnonzero(self.episode_index == episode.index)


def vector_column(table: pa.Table, name: str, rows: np.ndarray) -> np.ndarray:
    """(len(rows), d) float64 values of a scalar or list column."""
    column = table.column(name).take(pa.array(rows)).combine_chunks()
    if pa.types.is_list(column.type) or pa.types.is_large_list(column.type) or pa.types.is_fixed_size_list(column.type):
        widths = np.unique(pc.list_value_length(column).to_numpy(zero_copy_only=False))
        if len(widths) > 1:
            raise ValueError(f"rows of different lengths {widths.tolist()}")
        width = int(widths[0]) if len(widths) else 0
        return column.flatten().to_numpy(zero_copy_only=False).astype(np.float64).reshape(len(rows), width)
    return column.to_numpy(zero_copy_only=False).astype(np.float64).reshape(len(rows), 1)


def data_columns(mapping: FeatureMapping) -> list[str]:
    """The parquet columns reading needs."""
    mapped = [c.feature for k, c in mapping.columns.items() if k != "image"]
    return list(dict.fromkeys(["episode_index", "frame_index", "timestamp", *mapped]))


def read_episode(
    layout: Layout, tables: TableCache, episode: Episode, with_images: bool = True
) -> tuple[dict[str, np.ndarray], list[str]]:
    """Values of one episode in ISP's convention (module docstring) and the problems found."""
    meta, mapping = layout.meta, layout.mapping
    where = meta.where(episode.data_file)
    problems: list[str] = []
    table, rows = tables.rows(episode)
    length = len(rows)
    if length != episode.length:
        problems.append(
            f"{where}: episode {episode.index}: {length} frames, but meta/episodes gives length {episode.length}"
        )
        return {}, problems
    if length == 0:
        problems.append(f"{where}: episode {episode.index}: zero-length episode")
        return {}, problems
    frame_index = table.column("frame_index").take(pa.array(rows)).to_numpy()
    timestamp = table.column("timestamp").take(pa.array(rows)).to_numpy().astype(np.float64)
    order = np.argsort(frame_index, kind="stable")
    if not np.array_equal(frame_index[order], np.arange(length)):
        problems.append(f"{where}: episode {episode.index}/frame_index: not 0..{length - 1} (shape ({length},))")
        return {}, problems
    rows, timestamp = rows[order], timestamp[order]
    off = np.abs(timestamp - np.arange(length) / meta.fps)
    if (off > TIMESTAMP_TOLERANCE_S).any():
        step = int(np.flatnonzero(off > TIMESTAMP_TOLERANCE_S)[0])
        problems.append(
            f"{where}: episode {episode.index}/timestamp: {timestamp[step]:.6f}s at frame {step}, expected {step / meta.fps:.6f}s "
            f"at fps {meta.fps:g} (tolerance {TIMESTAMP_TOLERANCE_S}s; shape ({length},))"
        )
    raw: dict[str, np.ndarray] = {}
    for ours, column in mapping.columns.items():
        if ours == "image":
            continue
        label = f"{where}: episode {episode.index}/{column}"
        try:
            values = column.take(vector_column(table, column.feature, rows))
        except (ValueError, pa.ArrowException) as exc:
            problems.append(f"{label}: unreadable ({exc})")
            continue
        bad = ~np.isfinite(values).all(1)
        if bad.any():
            problems.append(f"{label}: NaN or inf at step {int(np.flatnonzero(bad)[0])} (shape {values.shape})")
            continue
        raw[ours] = values
    out = _convert(raw, mapping, f"{where}: episode {episode.index}", problems)
    if with_images and layout.image_hw is not None and layout.videos_ok:
        key = mapping.columns["image"].feature
        span = episode.videos[key]
        frames, video_problems = decode_span(
            meta.root / span.file, meta.where(span.file), span.from_timestamp, length, meta.fps
        )
        problems += [f"{p} (episode {episode.index}, feature {key})" for p in video_problems]
        if not video_problems:
            out["image"] = frames
    return out, problems


def _convert(
    raw: dict[str, np.ndarray], mapping: FeatureMapping, label: str, problems: list[str]
) -> dict[str, np.ndarray]:
    """Mapped columns -> ISP's arrays; invalid orientations become problems."""
    out: dict[str, np.ndarray] = {}
    if "eef_pos" in raw:
        out["eef_pos"] = raw["eef_pos"]
    if "gripper" in raw:
        g = raw["gripper"]
        out["gripper_qpos"] = g if g.shape[1] == 2 else np.concatenate([g / 2, -g / 2], 1)
    if "eef_rot" in raw:
        bad = rotation_problem(raw["eef_rot"], mapping.rotation, ROTATION_TOLERANCE)
        if bad:
            problems.append(
                f"{label}/{mapping.columns['eef_rot']}: {bad[1]}; format {mapping.rotation} (shape {raw['eef_rot'].shape})"
            )
        else:
            out["eef_quat"] = matrix_to_quat(rotation_to_matrix(raw["eef_rot"], mapping.rotation))
    if "action" in raw:
        action = raw["action"]
        rot = action[:, 3:-1]
        bad = rotation_problem(rot, mapping.action_rotation, ROTATION_TOLERANCE)
        if bad:
            problems.append(
                f"{label}/{mapping.columns['action']}: {bad[1]}; format {mapping.action_rotation} (shape {action.shape})"
            )
        else:
            rot6d = matrix_to_rot6d(rotation_to_matrix(rot, mapping.action_rotation))
            out["action"] = np.concatenate([action[:, :3], rot6d, action[:, -1:]], 1)
    return out
