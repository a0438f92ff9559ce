"""Decode a dataset (robomimic HDF5 file or LeRobot directory) once into flat arrays (in memory or
a memory-mapped ``.npy`` cache).

All frames of the selected demos are concatenated in demo order:

    image (N, 3, H, W) uint8, eef_pos (N, 3), eef_quat (N, 4) xyzw, gripper_qpos (N, 2), action (N, 10)

(float32, world units), with ``episode_ends`` (E,) the cumulative demo lengths. A sample is then
index arithmetic on these arrays. The cache lives in ``<cache_dir>/<stem>-<key>/`` where the key
hashes the dataset's absolute path, its files' mtimes and sizes and the settings that change the decoded content;
it is written atomically, so a killed run never leaves half a cache behind.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from isp.atomic import atomic_directory
from isp.data.config import DataConfig
from isp.data.reader import open_hdf5
from isp.data.source import is_lerobot, open_source
from isp.errors import ConfigError, DatasetError

CACHE_VERSION = 2
FLOAT_ARRAYS: dict[str, int] = {"eef_pos": 3, "eef_quat": 4, "gripper_qpos": 2, "action": 10}
META_FILE = "meta.json"
CAMERA_CHUNK = 64  # frames per call of the camera pipeline while decoding


@dataclass
class EpisodeStore:
    """Decoded frames of the selected demos; ``arrays`` as in the module docstring."""

    arrays: dict[str, np.ndarray]
    episode_ends: np.ndarray
    demo_names: list[str]
    source: str
    cache_path: str | None = None
    image_convention: tuple[str, str] = ("opencv", "")  # how the file stored its images, and why

    @property
    def episode_starts(self) -> np.ndarray:
        return np.concatenate([[0], self.episode_ends[:-1]]).astype(np.int64)

    @property
    def episode_lengths(self) -> np.ndarray:
        return np.diff(np.concatenate([[0], self.episode_ends])).astype(np.int64)

    @property
    def n_frames(self) -> int:
        return int(self.episode_ends[-1])

    def __getstate__(self) -> dict:
        # A memory-mapped store travels to DataLoader workers as its path, not as its data.
        state = dict(self.__dict__)
        if self.cache_path is not None:
            state["arrays"] = None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        if self.arrays is None:
            self.arrays = _open_cache_arrays(Path(self.cache_path))


def _fingerprint(path: Path) -> dict:
    """(mtime, size) of the file, or of every file of a LeRobot directory."""
    if path.is_dir():
        files = sorted(p for p in path.rglob("*") if p.is_file())
        return {"files": [[str(p.relative_to(path)), p.stat().st_mtime_ns, p.stat().st_size] for p in files]}
    stat = path.stat()
    return {"mtime_ns": stat.st_mtime_ns, "size": stat.st_size}


def cache_key(config: DataConfig) -> dict:
    """What identifies a decoded cache: the dataset (path, mtimes, sizes) and the content-changing settings."""
    path = Path(config.path).resolve()
    return {
        "version": CACHE_VERSION,
        "path": str(path),
        **_fingerprint(path),
        "obs_keys": dict(sorted(config.obs_keys.items())),
        "n_demos": config.n_demos,
        "filter_key": config.filter_key,
        "action_format": config.action_format,
        "image_convention": config.image_convention,
        "camera": config.camera.to_dict(),
        "lerobot": [
            dict(sorted(config.lerobot_features.items())),
            config.lerobot_rotation,
            config.lerobot_action_rotation,
        ],
    }


def load_store(config: DataConfig) -> EpisodeStore:
    """Decode ``config.path`` (validating it) into memory, or reuse / build the cache under ``cache_dir``."""
    if not str(config.path):
        raise ConfigError("DataConfig.path is not set")
    path = Path(config.path)
    if not path.is_file() and not is_lerobot(path):
        open_hdf5(path)  # raises the one-line error for a missing file or a directory
    if config.cache_dir is None:
        arrays: dict[str, np.ndarray] = {}

        def allocate(name: str, shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
            arrays[name] = np.empty(shape, dtype)
            return arrays[name]

        names, ends, convention = _decode(config, allocate)
        return EpisodeStore(arrays, ends, names, str(path), image_convention=convention)
    key = cache_key(config)
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    directory = Path(config.cache_dir) / f"{path.stem}-{digest}"
    meta = _read_meta(directory)
    if meta is None or meta.get("key") != key:
        _build_cache(config, directory, key)
        meta = _read_meta(directory)
        if meta is None:
            raise DatasetError(f"{directory}: the cache just written cannot be read back")
    return EpisodeStore(
        _open_cache_arrays(directory),
        np.asarray(meta["episode_ends"], np.int64),
        list(meta["demo_names"]),
        str(path),
        str(directory),
        tuple(meta["image_convention"]),
    )


def _decode(
    config: DataConfig, allocate: Callable[[str, tuple[int, ...], np.dtype], np.ndarray]
) -> tuple[list[str], np.ndarray, tuple[str, str]]:
    """Validate and decode the selected episodes into arrays obtained from ``allocate``; upside-down
    (OpenGL-convention) images are flipped upright. Returns (episode names, episode ends, convention)."""
    with open_source(config) as source:
        flip = source.convention[0] == "opengl"
        camera = config.camera
        try:
            camera.check_input((*source.image_hw, 3))
        except ValueError as exc:
            raise DatasetError(f"{source.path}: {source.image_key}: {exc} (data.camera_crop)") from None
        ends = np.cumsum(source.lengths).astype(np.int64)
        n = int(ends[-1])
        h, w = camera.output_size(*source.image_hw)
        out = {"image": allocate("image", (n, 3, h, w), np.dtype(np.uint8))}
        for key, dim in FLOAT_ARRAYS.items():
            out[key] = allocate(key, (n, dim), np.dtype(np.float32))
        start = 0
        for i, length in enumerate(source.lengths):
            values = source.read(i)
            stop = start + length
            image = values["image"][:, ::-1] if flip else values["image"]
            for t in range(0, length, CAMERA_CHUNK):  # bounded float memory for large raw frames
                chunk = np.ascontiguousarray(image[t : t + CAMERA_CHUNK])
                out["image"][start + t : start + t + len(chunk)] = camera(chunk).transpose(0, 3, 1, 2)
            for key in FLOAT_ARRAYS:
                out[key][start:stop] = values[key]
            start = stop
    return source.names, ends, source.convention


def _build_cache(config: DataConfig, directory: Path, key: dict) -> None:
    maps: dict[str, np.memmap] = {}
    with atomic_directory(directory) as tmp:

        def allocate(name: str, shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
            maps[name] = np.lib.format.open_memmap(tmp / f"{name}.npy", mode="w+", dtype=dtype, shape=shape)
            return maps[name]

        names, ends, convention = _decode(config, allocate)
        for array in maps.values():
            array.flush()
        maps.clear()
        meta = {"key": key, "demo_names": names, "episode_ends": ends.tolist(), "image_convention": list(convention)}
        (tmp / META_FILE).write_text(json.dumps(meta))


def _read_meta(directory: Path) -> dict | None:
    try:
        meta = json.loads((directory / META_FILE).read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if not all((directory / f"{name}.npy").is_file() for name in ("image", *FLOAT_ARRAYS)):
        return None
    return meta


def _open_cache_arrays(directory: Path) -> dict[str, np.ndarray]:
    try:
        return {name: np.load(directory / f"{name}.npy", mmap_mode="r") for name in ("image", *FLOAT_ARRAYS)}
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{directory}: unreadable cache ({exc}); delete the folder to rebuild it") from None


__all__ = ["EpisodeStore", "load_store", "cache_key"]
