"""``inspect`` (what a file holds) and ``check`` (everything the loader relies on) for robomimic files
and (through :mod:`isp.data.lerobot.checks`) LeRobot directories."""

from __future__ import annotations

import os

import h5py
import numpy as np

from isp.data.actions import controller_mode
from isp.data.config import DEFAULT_OBS_KEYS
from isp.data.convention import image_convention
from isp.data.reader import (
    all_demo_names,
    data_group,
    mask_names,
    natural_key,
    open_hdf5,
    read_demo,
    read_env_args,
    scan_file,
    select_demos,
)
from isp.data.source import is_lerobot
from isp.errors import DatasetError

ACTION_KINDS = {
    ("actions_10d", 10): "absolute 10-D [pos, R[:, 0], R[:, 1], gripper] (actions_10d)",
    ("actions", 10): "absolute 10-D [pos, R[:, 0], R[:, 1], gripper]",
}


def _action_kind(source: str | None, dim: int | None, controller: str) -> str:
    if (source, dim) in ACTION_KINDS:
        return ACTION_KINDS[(source, dim)]
    if dim == 7:
        return {
            "absolute": "absolute 7-D [pos, rotvec, gripper]",
            "absolute_base": "absolute 7-D in the robot base frame (not supported)",
            "delta": "delta 7-D (needs `isp convert-delta`)",
        }.get(controller, "7-D, absolute or delta unknown (no controller config in env_args)")
    return f"unrecognised ({source} with {dim} columns)"


def inspect(path: str | os.PathLike, obs_keys: dict[str, str] | None = None) -> dict:
    """Describe a robomimic file: demos, steps, keys and per-step shapes, action kind, env, masks
    (a LeRobot directory: see :func:`isp.data.lerobot.checks.inspect`).

    Raises DatasetError only when the file is not a readable robomimic file at all.
    """
    if is_lerobot(path):
        from isp.data.lerobot import checks as lerobot_checks

        return lerobot_checks.inspect(path)
    path = str(path)
    obs_keys = dict(DEFAULT_OBS_KEYS if obs_keys is None else obs_keys)
    with open_hdf5(path) as f:
        names = all_demo_names(f, path)
        env_args = read_env_args(f, path)
        layout = scan_file(f, path, names, obs_keys)
        data = data_group(f, path)
        first = data[names[0]]
        obs = first.get("obs")
        obs_info = {}
        if isinstance(obs, h5py.Group):
            for key, ds in obs.items():
                if isinstance(ds, h5py.Dataset):
                    obs_info[key] = {"step_shape": list(ds.shape[1:]), "dtype": str(ds.dtype)}
        lengths = []
        for name in names:
            ds = data[name].get(layout.action_source or "actions")
            lengths.append(int(ds.shape[0]) if isinstance(ds, h5py.Dataset) and ds.ndim >= 1 else 0)
        masks = {}
        if isinstance(f.get("mask"), h5py.Group):
            for key, ds in f["mask"].items():
                masks[key] = int(ds.shape[0]) if isinstance(ds, h5py.Dataset) and ds.ndim == 1 else None
        return {
            "path": path,
            "n_demos": len(names),
            "n_steps": int(sum(lengths)),
            "length_min": int(min(lengths)),
            "length_max": int(max(lengths)),
            "length_mean": float(np.mean(lengths)),
            "env_name": (env_args or {}).get("env_name"),
            "controller": controller_mode(env_args),
            "action_source": layout.action_source,
            "action_kind": _action_kind(layout.action_source, layout.action_dim, layout.controller),
            "demo_keys": sorted(first.keys()),
            "obs": obs_info,
            "image_hw": list(layout.image_hw) if layout.image_hw else None,
            "image_convention": list(image_convention("auto", env_args, path)),
            "masks": masks,
            "env_args": env_args,
        }


def check(
    path: str | os.PathLike,
    obs_keys: dict[str, str] | None = None,
    filter_key: str | None = None,
    action_format: str = "auto",
    read_images: bool = True,
    lerobot: dict | None = None,
) -> list[str]:
    """Every problem the loader would stop at, one line each (empty list: the file is usable).

    Checks masks (empty, unknown demos), structure (groups, keys, dtypes, shapes, HWC uint8
    images, equal lengths, no zero-length demos), action kind (delta files are refused) and values
    (NaN/inf, unit quaternions, orthonormal rotation columns, readable chunks) of every demo (of
    ``filter_key`` if given). ``read_images=False`` checks the image datasets' layout without
    decompressing them. Raises DatasetError when the file cannot be read as robomimic at all.
    A LeRobot directory is checked by :func:`isp.data.lerobot.checks.check` with the mapping
    ``lerobot`` (the DataConfig fields ``lerobot_features``, ``lerobot_rotation``,
    ``lerobot_action_rotation``; ``filter_key`` names a split).
    """
    if is_lerobot(path):
        from isp.data.lerobot import checks as lerobot_checks

        settings = lerobot or {}
        return lerobot_checks.check(
            path,
            settings.get("lerobot_features"),
            settings.get("lerobot_rotation", ""),
            settings.get("lerobot_action_rotation", ""),
            filter_key,
            read_images,
        )
    path = str(path)
    obs_keys = dict(DEFAULT_OBS_KEYS if obs_keys is None else obs_keys)
    problems: list[str] = []
    with open_hdf5(path) as f:
        existing = all_demo_names(f, path)
        problems.extend(_mask_problems(f, path, existing))
        if filter_key is not None:
            names = select_demos(f, path, filter_key, None)
        else:
            names = existing
        layout = scan_file(f, path, names, obs_keys, action_format)
        problems.extend(layout.problems)
        for name in names:
            if name in layout.bad_demos or layout.action_source is None:
                continue
            _, demo_problems = read_demo(f, layout, name, obs_keys, with_images=read_images)
            problems.extend(demo_problems)
    return problems


def _mask_problems(f: h5py.File, path: str, existing: list[str]) -> list[str]:
    masks = f.get("mask")
    if masks is None:
        return []
    if not isinstance(masks, h5py.Group):
        return [f"{path}: mask: expected a group of demo-name lists"]
    problems = []
    known = set(existing)
    for key in sorted(masks.keys(), key=natural_key):
        try:
            names = mask_names(f, path, key)
        except DatasetError as exc:
            problems.append(str(exc))
            continue
        unknown = [n for n in names if n not in known]
        if unknown:
            problems.append(f"{path}: mask/{key}: lists {len(unknown)} demo(s) not in 'data', e.g. {unknown[0]!r}")
    return problems
