"""robomimic HDF5 -> LeRobot v3.0 directory, and LeRobot directory -> robomimic HDF5.

The LeRobot side (what ``LeRobotDataset`` reads)::

    observation.images.eye_in_hand  video (H, W, 3), all episodes in one MP4 (LeRobot's defaults:
                                    AV1 via libsvtav1, yuv420p, key frame every 2 frames, crf 30)
    observation.state               float32 (9,) [eef_pos (3), eef_quat xyzw (4), gripper_qpos (2)]
    action                          float32 (10,) absolute [pos, R[:, 0], R[:, 1], gripper]

plus LeRobot's bookkeeping columns, ``meta/stats.json``, ``meta/tasks.parquet`` (one task), and
``meta/isp.json`` holding the source's ``env_args`` and the feature mapping, so ``isp train`` reads
an exported directory without being told the mapping. Images are written upright.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from isp.atomic import atomic_directory
from isp.data.config import DEFAULT_OBS_KEYS, DataConfig
from isp.data.lerobot.reader import ISP_META
from isp.data.source import dataset_env_args, open_source
from isp.errors import DatasetError
from isp.geometry.actions import to_rotvec_action

IMAGE_KEY = "observation.images.eye_in_hand"
STATE_NAMES = ["eef_x", "eef_y", "eef_z", "eef_qx", "eef_qy", "eef_qz", "eef_qw", "gripper_qpos_0", "gripper_qpos_1"]
ACTION_NAMES = ["x", "y", "z", "r00", "r10", "r20", "r01", "r11", "r21", "gripper"]
#: how ``isp train`` reads an exported directory (stored in meta/isp.json)
EXPORT_MAPPING = {
    "lerobot_features": {
        "image": IMAGE_KEY,
        "eef_pos": "observation.state[0:3]",
        "eef_rot": "observation.state[3:7]",
        "gripper": "observation.state[7:9]",
        "action": "action",
    },
    "lerobot_rotation": "quat_xyzw",
    "lerobot_action_rotation": "rot6d",
}
CHUNK_FILE = "chunk-000/file-000"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
SCALAR = {"dtype": "float32", "shape": [1], "names": None}
INDEX = {"dtype": "int64", "shape": [1], "names": None}


def _vector(values: np.ndarray) -> pa.FixedSizeListArray:
    values = np.ascontiguousarray(values, np.float32)
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])


def _stats(values: np.ndarray) -> dict[str, list]:
    """LeRobot's per-feature statistics over frames (axis 0)."""
    return {
        "min": values.min(0).tolist(),
        "max": values.max(0).tolist(),
        "mean": values.mean(0).tolist(),
        "std": values.std(0).tolist(),
        "count": [int(len(values))],
    }


def _image_stats(
    sums: np.ndarray, squares: np.ndarray, low: np.ndarray, high: np.ndarray, pixels: int, count: int
) -> dict[str, list]:
    """Per-channel statistics of pixel values in [0, 1] over ``count`` frames, shaped (3, 1, 1) as LeRobot stores them."""
    mean = sums / pixels
    std = np.sqrt(np.maximum(squares / pixels - mean**2, 0))
    shape = lambda v: np.asarray(v, np.float64).reshape(3, 1, 1).tolist()  # noqa: E731
    return {
        "min": shape(low / 255),
        "max": shape(high / 255),
        "mean": shape(mean / 255),
        "std": shape(std / 255),
        "count": [count],
    }


def _tasks_table(task: str) -> pa.Table:
    """``meta/tasks.parquet`` as pandas would write it: the task text is the index."""
    table = pa.table({"task_index": pa.array([0], pa.int64()), "task": pa.array([task])})
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
    }
    return table.replace_schema_metadata({"pandas": json.dumps(pandas_meta)})


def export_lerobot(
    src: str | os.PathLike,
    out: str | os.PathLike,
    fps: int | None = None,
    task: str | None = None,
    codec: str = "libsvtav1",
    crf: int | None = 30,
    gop: int | None = 2,
) -> Path:
    """Write the demos of robomimic file ``src`` as a LeRobot v3.0 dataset directory ``out``.

    ``fps`` defaults to the file's ``env_args`` control frequency; ``task`` to its env name.
    """
    from isp.data.lerobot.video import encode

    env_args = dataset_env_args(src) or {}
    kwargs = env_args.get("env_kwargs") or {}
    fps = fps or kwargs.get("control_freq")
    if not fps:
        raise DatasetError(f"{src}: data/env_args: no env_kwargs.control_freq to take the frame rate from; pass --fps")
    task = task or env_args.get("env_name") or "demonstration"
    config = DataConfig(path=src)
    frames: list[np.ndarray] = []
    state, action, episode, frame_index = [], [], [], []
    pixel_sum, pixel_square, pixel_min, pixel_max = np.zeros(3), np.zeros(3), np.full(3, 255.0), np.zeros(3)
    with open_source(config) as source:
        flip = source.convention[0] == "opengl"
        for i, length in enumerate(source.lengths):
            values = source.read(i)
            image = values["image"][:, ::-1] if flip else values["image"]
            frames.extend(image)
            pixels = image.reshape(-1, 3).astype(np.float64)
            pixel_sum += pixels.sum(0)
            pixel_square += (pixels**2).sum(0)
            pixel_min, pixel_max = np.minimum(pixel_min, pixels.min(0)), np.maximum(pixel_max, pixels.max(0))
            state.append(np.concatenate([values["eef_pos"], values["eef_quat"], values["gripper_qpos"]], 1))
            action.append(values["action"])
            episode.append(np.full(length, i, np.int64))
            frame_index.append(np.arange(length, dtype=np.int64))
        lengths = list(source.lengths)
    if frames[0].shape[0] % 2 or frames[0].shape[1] % 2:
        raise DatasetError(
            f"{src}: obs/{DEFAULT_OBS_KEYS['image']}: yuv420p video needs even image sizes, got {frames[0].shape[:2]}"
        )
    state_all, action_all = np.concatenate(state), np.concatenate(action)
    frame_all = np.concatenate(frame_index)
    n = len(frame_all)
    height, width = frames[0].shape[:2]
    ends = np.cumsum(lengths)
    starts = ends - np.asarray(lengths)
    out = Path(out)
    with atomic_directory(out) as tmp:
        stream = encode(
            tmp / VIDEO_PATH.format(video_key=IMAGE_KEY, chunk_index=0, file_index=0), frames, int(fps), codec, crf, gop
        )
        data = pa.table(
            {
                "observation.state": _vector(state_all),
                "action": _vector(action_all),
                "timestamp": pa.array((frame_all / fps).astype(np.float32)),
                "frame_index": pa.array(frame_all),
                "episode_index": pa.array(np.concatenate(episode)),
                "index": pa.array(np.arange(n, dtype=np.int64)),
                "task_index": pa.array(np.zeros(n, np.int64)),
            }
        )
        (tmp / "data/chunk-000").mkdir(parents=True)
        pq.write_table(data, tmp / f"data/{CHUNK_FILE}.parquet")
        video_col = f"videos/{IMAGE_KEY}"
        zeros = pa.array(np.zeros(len(lengths), np.int64))
        episodes = pa.table(
            {
                "episode_index": pa.array(np.arange(len(lengths), dtype=np.int64)),
                "tasks": pa.array([[task]] * len(lengths), pa.list_(pa.string())),
                "length": pa.array(np.asarray(lengths, np.int64)),
                "data/chunk_index": zeros,
                "data/file_index": zeros,
                "dataset_from_index": pa.array(starts.astype(np.int64)),
                "dataset_to_index": pa.array(ends.astype(np.int64)),
                f"{video_col}/chunk_index": zeros,
                f"{video_col}/file_index": zeros,
                f"{video_col}/from_timestamp": pa.array(starts / fps),
                f"{video_col}/to_timestamp": pa.array(ends / fps),
                "meta/episodes/chunk_index": zeros,
                "meta/episodes/file_index": zeros,
            }
        )
        (tmp / "meta/episodes/chunk-000").mkdir(parents=True)
        pq.write_table(episodes, tmp / f"meta/episodes/{CHUNK_FILE}.parquet")
        pq.write_table(_tasks_table(task), tmp / "meta/tasks.parquet")
        stats = {
            IMAGE_KEY: _image_stats(pixel_sum, pixel_square, pixel_min, pixel_max, n * height * width, n),
            "observation.state": _stats(state_all),
            "action": _stats(action_all),
            "timestamp": _stats(data.column("timestamp").to_numpy()[:, None]),
            **{
                k: _stats(data.column(k).to_numpy()[:, None].astype(np.float64))
                for k in ("frame_index", "episode_index", "index", "task_index")
            },
        }
        video_info = {
            "video.height": height,
            "video.width": width,
            "video.codec": stream.codec,
            "video.pix_fmt": stream.pix_fmt,
            "video.is_depth_map": False,
            "video.fps": int(fps),
            "video.channels": 3,
            "has_audio": False,
        }
        features = {
            IMAGE_KEY: {
                "dtype": "video",
                "shape": [height, width, 3],
                "names": ["height", "width", "channels"],
                "info": video_info,
            },
            "observation.state": {"dtype": "float32", "shape": [9], "names": STATE_NAMES},
            "action": {"dtype": "float32", "shape": [10], "names": ACTION_NAMES},
            "timestamp": SCALAR,
            "frame_index": INDEX,
            "episode_index": INDEX,
            "index": INDEX,
            "task_index": INDEX,
        }
        robots = kwargs.get("robots") or []
        info = {
            "codebase_version": "v3.0",
            "robot_type": str(robots[0]).lower() if robots else None,
            "total_episodes": len(lengths),
            "total_frames": n,
            "total_tasks": 1,
            "chunks_size": 1000,
            "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200,
            "fps": int(fps),
            "splits": {"train": f"0:{len(lengths)}"},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH,
            "features": features,
        }
        (tmp / "meta/info.json").write_text(json.dumps(info, indent=4))
        (tmp / "meta/stats.json").write_text(json.dumps(stats, indent=4))
        isp_env_args = {**env_args, "isp": {**(env_args.get("isp") or {}), "image_convention": "opencv (upright)"}}
        isp_meta = {"source": str(Path(src).resolve()), "env_args": isp_env_args, "mapping": EXPORT_MAPPING}
        (tmp / ISP_META).write_text(json.dumps(isp_meta, indent=2))
    return out


def export_robomimic(src: str | os.PathLike, out: str | os.PathLike, config: DataConfig | None = None) -> Path:
    """Write the episodes of LeRobot directory ``src`` (read with ``config``'s mapping, or the one
    stored by ``isp export``) as a robomimic HDF5 file ``out`` with ISP's observation keys, their
    ``next_obs``, 7-D ``actions`` [pos, rotvec, gripper], ``actions_10d`` and ``dones``."""
    config = config or DataConfig()
    config = config.replace(path=src)
    env_args = dataset_env_args(src) or {}
    env_args = {**env_args, "isp": {**(env_args.get("isp") or {}), "image_convention": "opencv (upright)"}}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    try:
        _write_robomimic(config, tmp, env_args)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, out)
    return out


def _write_next_obs(demo: h5py.Group, length: int) -> None:
    """robomimic's ``next_obs/<key>[t] = obs/<key>[t + 1]``; a recording has no observation after its
    last action, so the last row repeats the last observation. Images are a virtual dataset over
    ``obs/<key>`` (stored once; the source file "." keeps it valid when the file is moved)."""
    following = np.minimum(np.arange(length) + 1, length - 1)
    for key, value in demo["obs"].items():
        if key != DEFAULT_OBS_KEYS["image"]:
            demo.create_dataset(f"next_obs/{key}", data=value[()][following])
            continue
        layout = h5py.VirtualLayout(shape=value.shape, dtype=value.dtype)
        source = h5py.VirtualSource(".", value.name, shape=value.shape)
        if length > 1:
            layout[: length - 1] = source[1:]
        layout[length - 1 :] = source[length - 1 :]
        demo.create_virtual_dataset(f"next_obs/{key}", layout)


def _write_robomimic(config: DataConfig, path: Path, env_args: dict) -> None:
    total = 0
    with open_source(config) as source, h5py.File(path, "w") as f:
        flip = source.convention[0] == "opengl"
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps(env_args)
        for i, length in enumerate(source.lengths):
            values = source.read(i)
            demo = data.create_group(f"demo_{i}")
            demo.attrs["num_samples"] = length
            image = values["image"][:, ::-1] if flip else values["image"]
            demo.create_dataset(
                f"obs/{DEFAULT_OBS_KEYS['image']}",
                data=np.ascontiguousarray(image),
                compression="gzip",
                compression_opts=4,
            )
            for ours in ("eef_pos", "eef_quat", "gripper_qpos"):
                demo.create_dataset(f"obs/{DEFAULT_OBS_KEYS[ours]}", data=values[ours])
            _write_next_obs(demo, length)
            demo.create_dataset("actions", data=to_rotvec_action(values["action"]))
            demo.create_dataset("actions_10d", data=values["action"])
            demo.create_dataset("dones", data=(np.arange(length) == length - 1).astype(np.int64))
            total += length
        data.attrs["total"] = total
