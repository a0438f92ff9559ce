"""Delta -> absolute actions for robomimic / MimicGen files, by replaying their simulator states.

A delta OSC action ``[dp (3), dr (3), gripper]`` in [-1, 1] is scaled to the controller's output
range, ``s(x) = (clip(x, in_min, in_max) - in_mid) * (out_max - out_min) / (in_max - in_min) + out_mid``,
and applied to the grip-site pose the controller measured when the action was given (the pose of
``states[t]``, which we recover by setting the simulator to that state):

    goal_pos = p_t + B s(dp),        goal_R = exp([B s(dr)]x) R_t

with ``B`` the robot base orientation when the controller's reference frame is the base (identity
for the world frame, and the same thing for the tabletop Panda, whose base is not rotated).
The new file holds ``actions`` (T, 7) ``[goal_pos, rotvec(goal_R), gripper]``, ``actions_10d``
(T, 10) ``[goal_pos, goal_R[:, 0], goal_R[:, 1], gripper]`` and ``env_args`` whose controller takes
absolute world-frame poses. ``obs/robot0_eef_quat`` (and ``next_obs/``) become the grip-site
orientation, the frame of the actions and of :class:`isp.sim.env.SimEnv` (robosuite's hand-body
quaternion is kept as ``robot0_eef_quat_hand``): the site is fixed in the hand, so
``R_site = R_hand C`` with ``C`` read from the model. Everything else is copied unchanged.
"""

from __future__ import annotations

import copy
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from isp.errors import DatasetError
from isp.geometry.actions import to_rotvec_action
from isp.geometry.rotations import (
    matrix_to_quat,
    matrix_to_rot6d,
    quat_to_matrix,
    rotvec_to_matrix,
)


@dataclass(frozen=True)
class DeltaScaling:
    """Per-dimension affine map of a delta OSC controller from inputs to (m, rad) outputs, (6,) each."""

    in_min: np.ndarray
    in_max: np.ndarray
    out_min: np.ndarray
    out_max: np.ndarray
    base_frame: bool

    def scale(self, delta: np.ndarray) -> np.ndarray:
        """(T, 6) inputs -> (T, 6) metres / radians."""
        x = np.clip(delta, self.in_min, self.in_max)
        in_mid, out_mid = (self.in_max + self.in_min) / 2, (self.out_max + self.out_min) / 2
        return (x - in_mid) * (self.out_max - self.out_min) / (self.in_max - self.in_min) + out_mid


def _six(value: Any, default: float) -> np.ndarray:
    arr = np.asarray(default if value is None else value, dtype=np.float64)
    return np.broadcast_to(arr, (6,)).copy() if arr.size in (1, 6) else None


def _arm_config(env_args: dict[str, Any], path: str) -> dict[str, Any]:
    """The arm's controller dict (robosuite 1.5 composite ``body_parts.right`` or 1.4 flat)."""
    configs = (env_args.get("env_kwargs") or {}).get("controller_configs")
    if not isinstance(configs, dict):
        raise DatasetError(f"{path}: data/env_args: no env_kwargs.controller_configs to read the delta scaling from")
    if "body_parts" in configs:
        parts = configs["body_parts"]
        arm = parts.get("right") or next((v for v in parts.values() if "OSC" in str(v.get("type", ""))), None)
        if arm is None:
            raise DatasetError(f"{path}: data/env_args: controller_configs.body_parts has no OSC arm controller")
        return arm
    return configs


def delta_scaling(env_args: dict[str, Any], path: str = "<file>") -> DeltaScaling:
    arm = _arm_config(env_args, path)
    if "OSC" not in str(arm.get("type", "")).upper() or "POSE" not in str(arm.get("type", "")).upper():
        raise DatasetError(
            f"{path}: data/env_args: controller type {arm.get('type')!r} is not OSC_POSE; only OSC pose deltas can be converted"
        )
    delta = arm.get("control_delta", str(arm.get("input_type", "delta")).lower() == "delta")
    if not delta:
        raise DatasetError(f"{path}: data/env_args: the controller already takes absolute poses; nothing to convert")
    fields = {
        k: _six(arm.get(k), d)
        for k, d in (("input_min", -1.0), ("input_max", 1.0), ("output_min", -0.05), ("output_max", 0.05))
    }
    bad = [k for k, v in fields.items() if v is None]
    if bad:
        raise DatasetError(f"{path}: data/env_args: controller {', '.join(bad)} must be a number or 6 numbers")
    # robosuite 1.4 deltas are in the world frame; 1.5 has input_ref_frame (default base)
    base_frame = "control_delta" not in arm and str(arm.get("input_ref_frame", "base")).lower() == "base"
    return DeltaScaling(
        fields["input_min"], fields["input_max"], fields["output_min"], fields["output_max"], base_frame
    )


def absolute_env_args(env_args: dict[str, Any], path: str = "<file>") -> dict[str, Any]:
    """A copy of ``env_args`` whose arm controller takes absolute world-frame poses."""
    out = copy.deepcopy(env_args)
    arm = _arm_config(out, path)
    arm["input_type"] = "absolute"
    arm["input_ref_frame"] = "world"
    if "control_delta" in arm:
        arm["control_delta"] = False
    out.setdefault("isp", {})["converted_from_delta"] = True
    return out


class StateReplayer:
    """Grip-site poses of flattened MuJoCo states of a task's model (no rendering)."""

    def __init__(self, env_args: dict[str, Any], path: str = "<file>"):
        from isp.sim.env import make_env
        from isp.sim.tasks import task_for_env_name

        try:
            task = (env_args.get("isp") or {}).get("task") or task_for_env_name(env_args["env_name"]).name
        except Exception as exc:  # ConfigError from the task table, KeyError without env_name
            raise DatasetError(f"{path}: data/env_args: cannot rebuild its environment ({exc})") from exc
        self.env = make_env(task, render=False)
        self.sim = self.env.robosuite_env.sim
        robot = self.env.robosuite_env.robots[0]
        self.site = robot.eef_site_id["right"]
        self.hand = self.sim.model.body_name2id(
            robot.robot_model.eef_name["right"]
            if isinstance(robot.robot_model.eef_name, dict)
            else robot.robot_model.eef_name
        )
        self.base = self.sim.model.body_name2id(robot.robot_model.root_body)
        # the grip-site pose depends only on the robot's joints, which robosuite puts first in qpos
        # (arm, then gripper): only those entries of a state are used, so a file recorded in a model
        # whose objects differ from ours (robosuite 1.4, MimicGen's own assets) still converts
        joints = [*robot._ref_joint_pos_indexes, *robot._ref_gripper_joint_pos_indexes["right"]]
        if list(joints) != list(range(len(joints))):
            raise DatasetError(
                f"{path}: the robot's joints are not the first entries of qpos ({joints}); cannot replay states"
            )
        self.n_robot_qpos = len(joints)
        self.sim.forward()
        hand_rot = np.array(self.sim.data.body_xmat[self.hand]).reshape(3, 3)
        site_rot = np.array(self.sim.data.site_xmat[self.site]).reshape(3, 3)
        self.hand_to_site = hand_rot.T @ site_rot  # C in R_site = R_hand C

    def site_pose(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """State [time, qpos, qvel] -> grip-site position (3,), rotation (3, 3), base rotation (3, 3);
        only the robot's joint positions ``state[1 : 1 + n_robot_qpos]`` are read."""
        self.sim.data.qpos[: self.n_robot_qpos] = np.asarray(state[1 : 1 + self.n_robot_qpos], dtype=np.float64)
        self.sim.forward()
        data = self.sim.data
        return (
            np.array(data.site_xpos[self.site]),
            np.array(data.site_xmat[self.site]).reshape(3, 3),
            np.array(data.body_xmat[self.base]).reshape(3, 3),
        )

    def close(self) -> None:
        self.env.close()


def delta_to_absolute(
    actions: np.ndarray, states: np.ndarray, scaling: DeltaScaling, replayer: StateReplayer
) -> np.ndarray:
    """(T, 7) delta actions + (T, S) states -> (T, 10) absolute actions [pos, R[:,0], R[:,1], gripper]."""
    scaled = scaling.scale(actions[:, :6])
    out = np.empty((len(actions), 10))
    for t, (state, delta) in enumerate(zip(states, scaled)):
        pos, rot, base = replayer.site_pose(state)
        frame = base if scaling.base_frame else np.eye(3)
        goal_rot = rotvec_to_matrix(frame @ delta[3:6]) @ rot
        out[t, :3] = pos + frame @ delta[:3]
        out[t, 3:9] = matrix_to_rot6d(goal_rot)
    out[:, 9] = actions[:, 6]
    return out


@dataclass
class ConversionSummary:
    path: str
    demos: int
    steps: int
    seconds: float

    def __str__(self) -> str:
        return (
            f"{self.path}: {self.demos} demos, {self.steps} steps converted to absolute actions in {self.seconds:.1f} s"
        )


def _site_quats(hand_quats: np.ndarray, hand_to_site: np.ndarray) -> np.ndarray:
    return matrix_to_quat(quat_to_matrix(np.asarray(hand_quats, dtype=np.float64)) @ hand_to_site)


def convert_to_absolute(src: str | os.PathLike, dst: str | os.PathLike, progress: bool = True) -> ConversionSummary:
    """Write ``dst``: ``src`` with its delta actions replaced by absolute ones (see the module docstring)."""
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise DatasetError(f"{dst}: the output must be a new file, not the input")
    start = time.perf_counter()
    try:
        fin = h5py.File(src, "r")
    except OSError as exc:
        raise DatasetError(f"{src}: cannot be opened as HDF5 ({exc})") from exc
    tmp = dst.with_name(f".{dst.name}.partial")
    with fin:
        if "data" not in fin or "env_args" not in fin["data"].attrs:
            raise DatasetError(f"{src}: missing group 'data' or its attribute 'env_args'")
        env_args = json.loads(fin["data"].attrs["env_args"])
        scaling = delta_scaling(env_args, str(src))
        replayer = StateReplayer(env_args, str(src))
        demos = sorted(fin["data"].keys(), key=lambda k: (len(k), k))
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(demos), desc="convert", unit="demo", dynamic_ncols=True)
        steps = 0
        try:
            dst.parent.mkdir(parents=True, exist_ok=True)
            with h5py.File(tmp, "w") as fout:
                for name in fin.keys():
                    if name != "data":
                        fin.copy(fin[name], fout, name=name)
                data = fout.create_group("data")
                for key, value in fin["data"].attrs.items():
                    data.attrs[key] = value
                data.attrs["env_args"] = json.dumps(absolute_env_args(env_args, str(src)))
                for name in demos:
                    steps += _convert_demo(fin["data"][name], data, name, scaling, replayer, str(src))
                    if bar is not None:
                        bar.update(1)
            os.replace(tmp, dst)
        finally:
            replayer.close()
            if bar is not None:
                bar.close()
            if tmp.exists():
                tmp.unlink()
    return ConversionSummary(str(dst), len(demos), steps, time.perf_counter() - start)


def _convert_demo(
    demo: h5py.Group, data: h5py.Group, name: str, scaling: DeltaScaling, replayer: StateReplayer, path: str
) -> int:
    for key in ("actions", "states"):
        if key not in demo:
            raise DatasetError(f"{path}: data/{name}/{key}: missing key (states are needed to replay the deltas)")
    actions, states = np.asarray(demo["actions"], dtype=np.float64), np.asarray(demo["states"], dtype=np.float64)
    if actions.ndim != 2 or actions.shape[1] != 7:
        raise DatasetError(f"{path}: data/{name}/actions: expected shape (T, 7) delta OSC actions, got {actions.shape}")
    if states.ndim != 2 or states.shape[0] != actions.shape[0] or states.shape[1] < 1 + replayer.n_robot_qpos:
        raise DatasetError(
            f"{path}: data/{name}/states: expected shape ({actions.shape[0]}, >= {1 + replayer.n_robot_qpos}) "
            f"[time, robot joints, ...], got {states.shape}"
        )
    if not (np.all(np.isfinite(actions)) and np.all(np.isfinite(states))):
        raise DatasetError(f"{path}: data/{name}: actions or states contain NaN or inf")
    out = data.create_group(name)
    for key, value in demo.attrs.items():
        out.attrs[key] = value
    for key in demo.keys():
        if key in ("actions", "actions_10d", "obs", "next_obs"):
            continue
        demo.copy(demo[key], out, name=key)
    for group in ("obs", "next_obs"):
        if group not in demo:
            continue
        target = out.create_group(group)
        for key in demo[group].keys():
            if key == "robot0_eef_quat":
                hand = np.asarray(demo[group][key])
                target.create_dataset("robot0_eef_quat", data=_site_quats(hand, replayer.hand_to_site))
                target.create_dataset("robot0_eef_quat_hand", data=hand)
            elif key != "robot0_eef_quat_hand":
                demo[group].copy(demo[group][key], target, name=key)
    absolute = delta_to_absolute(actions, states, scaling, replayer)
    out.create_dataset("actions", data=to_rotvec_action(absolute))
    out.create_dataset("actions_10d", data=absolute)
    out.attrs["num_samples"] = int(actions.shape[0])
    return int(actions.shape[0])
