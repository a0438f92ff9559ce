"""Small valid robomimic HDF5 files for tests and benchmarks: random images, smooth absolute poses.

The poses follow a smooth random path near the workspace centre with the gripper pointing down
(rotation angle near pi, so stored rotation vectors flip sign between steps as in real data). The
action at step t is the pose of step t + 1 (the last step repeats its own pose) with gripper
command -1 (open) for the first half of the demo and +1 (closed) after.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np

from isp.data.config import DEFAULT_OBS_KEYS
from isp.geometry.rotations import matrix_to_quat, matrix_to_rot6d, matrix_to_rotvec

ACTION_LAYOUTS = ("both", "7d", "10d")


def controller_env_args(env_name: str = "Lift", delta: bool = False) -> dict:
    """robomimic ``env_args`` of a robosuite 1.5 Panda with an OSC pose controller (absolute or delta)."""
    arm = {
        "type": "OSC_POSE",
        "input_type": "delta" if delta else "absolute",
        "input_ref_frame": "world" if not delta else "base",
    }
    return {
        "env_name": env_name,
        "type": 1,
        "env_kwargs": {"robots": ["Panda"], "controller_configs": {"type": "BASIC", "body_parts": {"right": arm}}},
    }


def _rot(axis: int, angle: np.ndarray) -> np.ndarray:
    """(L,) angles -> (L, 3, 3) rotations about coordinate axis 0/1/2."""
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(angle.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[..., axis, axis] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -s
    out[..., j, i] = s
    return out


def _smooth(rng: np.random.Generator, length: int, amplitude: float) -> np.ndarray:
    """(L,) a sum of three random low-frequency sinusoids, |value| <= amplitude."""
    t = np.arange(length) / max(length - 1, 1)
    freq = rng.uniform(0.3, 1.5, 3)
    phase = rng.uniform(0, 2 * np.pi, 3)
    weight = rng.dirichlet(np.ones(3))
    return amplitude * (weight[:, None] * np.sin(2 * np.pi * freq[:, None] * t + phase[:, None])).sum(0)


def random_trajectory(
    rng: np.random.Generator, length: int, center: tuple[float, float, float] = (0.0, 0.0, 0.8)
) -> dict[str, np.ndarray]:
    """Smooth poses of one demo: ``eef_pos`` (L, 3), ``rotation`` (L, 3, 3), ``gripper`` (L,) in {-1, 1}."""
    start = np.asarray(center) + np.array([rng.uniform(-0.12, 0.12), rng.uniform(-0.12, 0.12), rng.uniform(0.08, 0.2)])
    pos = start + np.stack([_smooth(rng, length, 0.06), _smooth(rng, length, 0.06), _smooth(rng, length, 0.04)], -1)
    yaw = rng.uniform(-np.pi, np.pi) + _smooth(rng, length, 0.6)
    tilt_x, tilt_y = _smooth(rng, length, 0.15), _smooth(rng, length, 0.15)
    down = _rot(0, np.full(length, np.pi))
    rotation = _rot(2, yaw) @ down @ _rot(0, tilt_x) @ _rot(1, tilt_y)
    gripper = np.where(np.arange(length) < length // 2, -1.0, 1.0)
    return {"eef_pos": pos, "rotation": rotation, "gripper": gripper}


def write_robomimic_file(
    path: str | os.PathLike,
    n_demos: int = 4,
    length: int | tuple[int, int] = (30, 50),
    image_size: int | tuple[int, int] = 84,
    actions: str | None = None,
    delta: bool = False,
    env_args: dict | None = None,
    seed: int = 0,
    center: tuple[float, float, float] = (0.0, 0.0, 0.8),
    next_obs: bool = False,
    compression: str | None = None,
    valid_fraction: float = 0.1,
    image_convention: str | None = "opencv",
) -> Path:
    """Write a valid robomimic file and return its path.

    Args:
        n_demos: number of demos ``demo_0 ... demo_{n-1}``.
        length: steps per demo, fixed or drawn uniformly from ``[lo, hi]``.
        image_size: eye-in-hand image (H, W) (or one int for square images), random uint8 HWC.
        actions: ``"both"`` = 7-D absolute ``actions`` [pos, rotvec, gripper] and ``actions_10d``
            [pos, R[:, 0], R[:, 1], gripper]; ``"7d"`` or ``"10d"`` = only ``actions`` in that layout.
            Default: ``"7d"`` for a delta file, ``"both"`` otherwise.
        delta: declare the controller as delta in ``env_args`` (the values stay absolute; this
            exercises the loader's refusal of delta files).
        env_args: replaces the generated ``env_args`` (``{}`` writes none).
        image_convention: stated in the generated ``env_args["isp"]`` (``None``: not stated, as in
            robomimic/MimicGen files, whose images the loader then flips).
        next_obs: also write ``next_obs/<key>`` (observations shifted by one step) as robomimic does.
        compression: h5py compression of every dataset (``"gzip"``, ``"lzf"`` or ``None``).
        valid_fraction: the last ``max(1, round(valid_fraction * n_demos))`` demos form
            ``mask/valid`` and the others ``mask/train`` (no ``valid`` mask for a single demo or
            ``valid_fraction=0``).
    """
    actions = ("7d" if delta else "both") if actions is None else actions
    if actions not in ACTION_LAYOUTS:
        raise ValueError(f"actions must be one of {ACTION_LAYOUTS}, got {actions!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    h, w = (image_size, image_size) if isinstance(image_size, int) else image_size
    lo, hi = (length, length) if isinstance(length, int) else length
    if env_args is None:
        env_args = controller_env_args(delta=delta)
        if image_convention is not None:
            env_args["isp"] = {"image_convention": image_convention}
    names = [f"demo_{i}" for i in range(n_demos)]
    total = 0
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        if env_args:
            data.attrs["env_args"] = json.dumps(env_args)
        for name in names:
            L = int(rng.integers(lo, hi + 1))
            traj = random_trajectory(rng, L, center)
            target = np.minimum(np.arange(L) + 1, L - 1)
            pos_a, rot_a, grip = traj["eef_pos"][target], traj["rotation"][target], traj["gripper"][:, None]
            act7 = np.concatenate([pos_a, matrix_to_rotvec(rot_a), grip], -1)
            act10 = np.concatenate([pos_a, matrix_to_rot6d(rot_a), grip], -1)
            opening = np.where(traj["gripper"] < 0, 0.04, 0.01)
            obs = {
                DEFAULT_OBS_KEYS["image"]: rng.integers(0, 256, (L, h, w, 3), dtype=np.uint8),
                DEFAULT_OBS_KEYS["eef_pos"]: traj["eef_pos"],
                DEFAULT_OBS_KEYS["eef_quat"]: matrix_to_quat(traj["rotation"]),
                DEFAULT_OBS_KEYS["gripper_qpos"]: np.stack([opening, -opening], -1),
            }
            demo = data.create_group(name)
            demo.attrs["num_samples"] = L
            kw = {"compression": compression} if compression else {}
            demo.create_dataset("actions", data=act10 if actions == "10d" else act7, **kw)
            if actions == "both":
                demo.create_dataset("actions_10d", data=act10, **kw)
            demo.create_dataset("states", data=rng.standard_normal((L, 32)), **kw)
            rewards = np.zeros(L)
            rewards[-1] = 1.0
            demo.create_dataset("rewards", data=rewards, **kw)
            demo.create_dataset("dones", data=(np.arange(L) == L - 1).astype(np.int64), **kw)
            for key, value in obs.items():
                demo.create_dataset(f"obs/{key}", data=value, **kw)
                if next_obs:
                    demo.create_dataset(f"next_obs/{key}", data=value[np.minimum(np.arange(L) + 1, L - 1)], **kw)
            total += L
        data.attrs["total"] = total
        n_valid = max(1, int(round(valid_fraction * n_demos))) if valid_fraction > 0 and n_demos > 1 else 0
        mask = f.create_group("mask")
        mask.create_dataset("train", data=np.array(names[: n_demos - n_valid], dtype="S"))
        if n_valid:
            mask.create_dataset("valid", data=np.array(names[n_demos - n_valid :], dtype="S"))
    return path
