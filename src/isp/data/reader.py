"""Reading and validating robomimic HDF5 files.

Layout (robomimic / MimicGen): ``data`` (attribute ``env_args``, JSON) holds ``demo_N`` groups with
``actions`` (L, 7 or 10), optional ``actions_10d`` (L, 10), ``obs/<key>``, ``states``, ``rewards``,
``dones`` and attribute ``num_samples``; ``mask/<filter>`` lists demo names.

Every problem is one line ``<file>: <demo>/<key>: <what> (shape ...)``. :func:`scan_file` and
:func:`read_demo` collect them (``isp data check`` prints all); the loader raises the first as an
:class:`isp.errors.DatasetError`.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from isp.data.actions import actions_to_10d, controller_mode, delta_advice, rot6d_orthonormality_error
from isp.errors import DatasetError

QUAT_TOLERANCE = 1e-3
ROT6D_TOLERANCE = 1e-3
#: agreement required between a 7-D absolute ``actions`` and ``actions_10d`` stored beside it
CONSISTENCY_TOLERANCE = 1e-3

#: our key -> trailing shape of the float observations
FLOAT_OBS: dict[str, tuple[int, ...]] = {"eef_pos": (3,), "eef_quat": (4,), "gripper_qpos": (2,)}


@dataclass
class FileLayout:
    """What the loader needs to know before reading values: demos, lengths, image size, action source."""

    path: str
    demo_names: list[str]
    lengths: list[int]
    image_hw: tuple[int, int] | None
    action_source: str | None  # "actions_10d" or "actions"
    action_dim: int | None  # stored dimension of the action source (7 or 10)
    controller: str  # "absolute", "delta" or "unknown" (from env_args)
    env_args: dict | None
    problems: list[str] = field(default_factory=list)
    bad_demos: set[str] = field(default_factory=set)  # demos with structure problems (values not readable)


def natural_key(name: str) -> list:
    """``demo_10`` sorts after ``demo_9``."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]


def open_hdf5(path: str | os.PathLike) -> h5py.File:
    """Open read-only; a missing, non-HDF5 or truncated file raises a one-line DatasetError."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such file")
    if path.is_dir():
        raise DatasetError(f"{path}: is a directory, expected a robomimic HDF5 file")
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise DatasetError(f"{path}: not a readable HDF5 file ({reason})") from None


def read_env_args(f: h5py.File, path: str) -> dict | None:
    """Parsed ``data.attrs['env_args']`` or None when absent."""
    raw = f["data"].attrs.get("env_args")
    if raw is None:
        return None
    if isinstance(raw, bytes):
        raw = raw.decode("utf-8", "replace")
    try:
        value = json.loads(str(raw))
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: data attribute 'env_args' is not valid JSON ({exc})") from None
    if not isinstance(value, dict):
        raise DatasetError(f"{path}: data attribute 'env_args' must be a JSON object, got {type(value).__name__}")
    return value


def data_group(f: h5py.File, path: str) -> h5py.Group:
    group = f.get("data")
    if not isinstance(group, h5py.Group):
        raise DatasetError(f"{path}: missing group 'data' (not a robomimic file? top-level keys: {sorted(f.keys())})")
    return group


def all_demo_names(f: h5py.File, path: str) -> list[str]:
    """Groups under ``data`` in demo order."""
    data = data_group(f, path)
    names = sorted((k for k, v in data.items() if isinstance(v, h5py.Group)), key=natural_key)
    if not names:
        raise DatasetError(f"{path}: group 'data' holds no demos")
    return names


def mask_names(f: h5py.File, path: str, filter_key: str) -> list[str]:
    """Demo names listed by ``mask/<filter_key>`` in demo order."""
    masks = f.get("mask")
    available = sorted(masks.keys()) if isinstance(masks, h5py.Group) else []
    if filter_key not in available:
        raise DatasetError(f"{path}: mask/{filter_key}: no such mask (masks in the file: {available or 'none'})")
    raw = masks[filter_key]
    if not isinstance(raw, h5py.Dataset) or raw.ndim != 1:
        raise DatasetError(f"{path}: mask/{filter_key}: expected a 1-D list of demo names, got {raw!r}")
    names = [n.decode() if isinstance(n, bytes) else str(n) for n in raw[()]]
    if not names:
        raise DatasetError(f"{path}: mask/{filter_key}: the mask is empty (shape {raw.shape})")
    return sorted(names, key=natural_key)


def select_demos(f: h5py.File, path: str, filter_key: str | None, n_demos: int | None) -> list[str]:
    """The demos a config asks for: the mask (or all demos), then the first ``n_demos``."""
    existing = all_demo_names(f, path)
    if filter_key is None:
        names = existing
    else:
        names = mask_names(f, path, filter_key)
        unknown = sorted(set(names) - set(existing), key=natural_key)
        if unknown:
            raise DatasetError(
                f"{path}: mask/{filter_key} lists {len(unknown)} demo(s) not in 'data', e.g. {unknown[0]!r}"
            )
    if n_demos is not None:
        if n_demos > len(names):
            where = f"mask/{filter_key}" if filter_key else "data"
            raise DatasetError(f"{path}: asked for the first {n_demos} demos but {where} has only {len(names)}")
        names = names[:n_demos]
    return names


def _dataset(group: h5py.Group, key: str) -> h5py.Dataset | None:
    item = group.get(key)
    return item if isinstance(item, h5py.Dataset) else None


def _check_float(problems: list[str], where: str, ds: h5py.Dataset, tail: tuple[int, ...]) -> int | None:
    """Problems with a float (L, *tail) dataset; returns L when its layout is right."""
    if ds.dtype.kind != "f":
        problems.append(f"{where}: expected a float array, got dtype {ds.dtype} (shape {ds.shape})")
        return None
    if ds.ndim != 1 + len(tail) or tuple(ds.shape[1:]) != tail:
        problems.append(f"{where}: expected shape (L, {', '.join(map(str, tail))}), got {ds.shape}")
        return None
    return int(ds.shape[0])


def _check_image(problems: list[str], where: str, ds: h5py.Dataset) -> tuple[int, tuple[int, int]] | None:
    """Problems with an image dataset, which must be HWC uint8 (L, H, W, 3)."""
    shape = tuple(ds.shape)
    if ds.ndim != 4 or shape[3] != 3:
        hint = " (looks channel-first; robomimic stores HWC)" if ds.ndim == 4 and shape[1] == 3 else ""
        problems.append(f"{where}: expected images of shape (L, H, W, 3) HWC{hint}, got {shape}")
        return None
    if ds.dtype != np.uint8:
        problems.append(f"{where}: expected uint8 images, got dtype {ds.dtype} (shape {shape})")
        return None
    return shape[0], (shape[1], shape[2])


def scan_file(
    f: h5py.File, path: str, names: list[str], obs_keys: dict[str, str], action_format: str = "auto"
) -> FileLayout:
    """Check the structure of the demos ``names`` (groups, keys, dtypes, shapes, lengths) without reading values."""
    env_args = read_env_args(f, path)
    data = data_group(f, path)
    layout = FileLayout(path, list(names), [], None, None, None, controller_mode(env_args), env_args)
    problems = layout.problems
    groups = {}
    for name in names:
        grp = data.get(name)
        if not isinstance(grp, h5py.Group):
            problems.append(f"{path}: {name}: missing group")
            layout.bad_demos.add(name)
            continue
        groups[name] = grp
    # actions_10d is used when the demos have it; each demo without it is then a problem of its own
    has_10d = [name for name, grp in groups.items() if _dataset(grp, "actions_10d") is not None]
    layout.action_source = "actions_10d" if has_10d else "actions"
    for name, grp in groups.items():
        before = len(problems)
        length = _scan_demo(problems, path, name, grp, obs_keys, layout)
        layout.lengths.append(length if length is not None else 0)
        if len(problems) > before:
            layout.bad_demos.add(name)
    if layout.action_dim == 7 and layout.action_source == "actions":
        if layout.controller == "delta":
            problems.insert(0, f"{path}: data/env_args: the controller takes {delta_advice(path)}")
        elif layout.controller == "absolute_base":
            problems.insert(
                0,
                f"{path}: data/env_args: absolute actions in the robot base frame (input_ref_frame is not 'world'); "
                "the loader needs world-frame poses like the eef observations",
            )
        elif layout.controller == "unknown" and action_format != "absolute":
            problems.insert(
                0,
                f"{path}: data/env_args: cannot tell whether the 7-D actions are absolute or delta (no pose controller "
                "config in env_args); if they are absolute poses, pass action_format='absolute' (`--absolute`)",
            )
    return layout


def _scan_demo(
    problems: list[str], path: str, name: str, grp: h5py.Group, obs_keys: dict[str, str], layout: FileLayout
) -> int | None:
    """Structure problems of one demo; returns its length when the action dataset is usable."""
    length = None
    key = layout.action_source
    ds = _dataset(grp, key)
    if ds is None:
        problems.append(
            f"{path}: {name}/{key}: missing key" + (" (other demos have it)" if key == "actions_10d" else "")
        )
    else:
        allowed = (10,) if key == "actions_10d" else (7, 10)
        if ds.dtype.kind != "f" or ds.ndim != 2 or ds.shape[1] not in allowed:
            problems.append(
                f"{path}: {name}/{key}: expected a float array of shape (L, {' or '.join(map(str, allowed))}), got {ds.shape} {ds.dtype}"
            )
        elif layout.action_dim is not None and ds.shape[1] != layout.action_dim:
            problems.append(
                f"{path}: {name}/{key}: shape {ds.shape}, but earlier demos have {layout.action_dim}-D actions"
            )
        else:
            layout.action_dim = int(ds.shape[1])
            length = int(ds.shape[0])
    if length == 0:
        problems.append(f"{path}: {name}: zero-length demo ({key} has shape {ds.shape})")
    num_samples = grp.attrs.get("num_samples")
    if length is not None and num_samples is not None and int(num_samples) != length:
        problems.append(f"{path}: {name}: attribute num_samples = {int(num_samples)} but {key} has {length} steps")
    obs = grp.get("obs")
    if not isinstance(obs, h5py.Group):
        problems.append(f"{path}: {name}/obs: missing group")
        return length
    for ours, theirs in obs_keys.items():
        where = f"{path}: {name}/obs/{theirs}"
        ds = _dataset(obs, theirs)
        if ds is None:
            problems.append(f"{where}: missing key (our '{ours}'; obs keys here: {sorted(obs.keys())})")
            continue
        if ours == "image":
            checked = _check_image(problems, where, ds)
            if checked is None:
                continue
            obs_len, hw = checked
            if layout.image_hw is None:
                layout.image_hw = hw
            elif hw != layout.image_hw:
                problems.append(
                    f"{where}: image size {hw}, but earlier demos have {layout.image_hw} (shape {ds.shape})"
                )
        else:
            obs_len = _check_float(problems, where, ds, FLOAT_OBS[ours])
            if obs_len is None:
                continue
        if length is not None and obs_len != length:
            problems.append(f"{where}: {obs_len} steps but {key} has {length} (shape {ds.shape})")
    return length


def _first_bad(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def read_demo(
    f: h5py.File, layout: FileLayout, name: str, obs_keys: dict[str, str], with_images: bool = True
) -> tuple[dict[str, np.ndarray], list[str]]:
    """Values of one demo (already scanned): float64 ``eef_pos``, ``eef_quat``, ``gripper_qpos``,
    ``action`` (L, 10) and, with ``with_images``, ``image`` (L, H, W, 3) uint8; plus value problems
    (NaN/inf, non-unit quaternions, non-orthonormal rotation columns, unreadable chunks)."""
    path = layout.path
    grp = data_group(f, path)[name]
    problems: list[str] = []
    out: dict[str, np.ndarray] = {}

    def read(where: str, ds: h5py.Dataset) -> np.ndarray | None:
        try:
            return ds[()]
        except (OSError, RuntimeError, ValueError) as exc:
            problems.append(
                f"{path}: {where}: unreadable ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__}; shape {ds.shape})"
            )
            return None

    def finite(where: str, value: np.ndarray) -> bool:
        bad = ~np.isfinite(value).reshape(len(value), -1).all(1)
        if bad.any():
            problems.append(f"{path}: {where}: NaN or inf at step {_first_bad(bad)} (shape {value.shape})")
            return False
        return True

    for ours, theirs in obs_keys.items():
        where = f"{name}/obs/{theirs}"
        if ours == "image":
            if with_images:
                value = read(where, grp["obs"][theirs])
                if value is not None:
                    out["image"] = value
            continue
        value = read(where, grp["obs"][theirs])
        if value is None or not finite(where, value):
            continue
        value = value.astype(np.float64)
        if ours == "eef_quat":
            err = np.abs(np.linalg.norm(value, axis=1) - 1)
            if (err > QUAT_TOLERANCE).any():
                step = _first_bad(err > QUAT_TOLERANCE)
                problems.append(
                    f"{path}: {where}: non-unit quaternion at step {step} (norm {np.linalg.norm(value[step]):.6g}, "
                    f"tolerance {QUAT_TOLERANCE}; shape {value.shape})"
                )
                continue
        out[ours] = value

    where = f"{name}/{layout.action_source}"
    raw = read(where, grp[layout.action_source])
    if raw is not None and finite(where, raw):
        action = actions_to_10d(raw)
        err = rot6d_orthonormality_error(action[:, 3:9])
        if (err > ROT6D_TOLERANCE).any():
            step = _first_bad(err > ROT6D_TOLERANCE)
            problems.append(
                f"{path}: {where}: rotation columns R[:, 0], R[:, 1] not orthonormal at step {step} "
                f"(error {err[step]:.3g}, so det[c0, c1, c0 x c1] != 1 after Gram-Schmidt; tolerance {ROT6D_TOLERANCE}; shape {raw.shape})"
            )
        else:
            out["action"] = action
            _check_consistency(problems, grp, layout, name, action, read)
    return out, problems


def _check_consistency(problems, grp, layout: FileLayout, name: str, action: np.ndarray, read) -> None:
    """``actions_10d`` must describe the same poses as a 7-D absolute ``actions`` stored beside it."""
    if layout.action_source != "actions_10d" or layout.controller != "absolute":
        return
    ds = _dataset(grp, "actions")
    if ds is None or ds.ndim != 2 or ds.shape != (len(action), 7) or ds.dtype.kind != "f":
        return
    raw = read(f"{name}/actions", ds)
    if raw is None or not np.isfinite(raw).all():
        return
    diff = np.abs(actions_to_10d(raw) - action).max(1)
    if (diff > CONSISTENCY_TOLERANCE).any():
        step = _first_bad(diff > CONSISTENCY_TOLERANCE)
        problems.append(
            f"{layout.path}: {name}/actions_10d: disagrees with the 7-D absolute 'actions' at step {step} "
            f"(max difference {diff[step]:.3g}; shape {action.shape})"
        )
