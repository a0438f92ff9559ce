"""Stored action layouts -> the 10-D absolute layout, and what the file's controller says they are.

Stored layouts:

* 7-D ``[position (3), rotation vector (3), gripper (1)]``: robosuite's absolute OSC pose input
  (target pose in the world frame). Converted through rotation matrices,
  ``[p, r, g] -> [p, R(r)[:, 0], R(r)[:, 1], g]``, so rotation vectors that flip by 2 pi near
  angle pi give continuous columns (no unwrapping of rotation vectors).
* 10-D ``[position, R[:, 0], R[:, 1], gripper]`` (``isp.geometry.actions``), taken as is.

A 7-D file must say that its controller is absolute in the world frame: robosuite 1.5
``input_type: "absolute"`` with ``input_ref_frame: "world"`` in
``env_args.env_kwargs.controller_configs.body_parts.<arm>``, or robosuite 1.4 / robomimic
``control_delta: false`` (1.4's OSC works in the world frame). Delta files (what MimicGen publishes) are refused with the command that
converts them.
"""

from __future__ import annotations

import numpy as np

from isp.geometry.actions import from_rotvec_action


def delta_advice(path: str) -> str:
    """How the refusal of a delta-action file is phrased (the loader and ``isp data check``)."""
    return f"delta (relative) actions; convert them to absolute actions with `isp convert-delta {path} OUT.hdf5`"


# robosuite defaults when the flag is absent: OSC and IK controllers take delta input.
_POSE_CONTROLLER_MARKERS = ("OSC", "IK")


def actions_to_10d(actions: np.ndarray) -> np.ndarray:
    """(L, 7) absolute [pos, rotvec, gripper] or (L, 10) -> (L, 10) float64 [pos, R[:, 0], R[:, 1], gripper]."""
    actions = np.asarray(actions, dtype=np.float64)
    if actions.ndim != 2 or actions.shape[1] not in (7, 10):
        raise ValueError(f"actions: expected shape (L, 7) or (L, 10), got {actions.shape}")
    if actions.shape[1] == 10:
        return actions.copy()
    return from_rotvec_action(actions)


def rot6d_orthonormality_error(rot6d: np.ndarray) -> np.ndarray:
    """(L, 6) two columns -> (L,) max(| |c0| - 1 |, | |c1| - 1 |, |c0 . c1|).

    Zero exactly when ``[c0, c1, c0 x c1]`` is a rotation matrix (det +1); a matrix with det -1
    cannot arise from two columns, so this is the whole test.
    """
    c0, c1 = rot6d[:, :3], rot6d[:, 3:6]
    return np.max(
        np.stack(
            [np.abs(np.linalg.norm(c0, axis=1) - 1), np.abs(np.linalg.norm(c1, axis=1) - 1), np.abs((c0 * c1).sum(1))],
            1,
        ),
        axis=1,
    )


def _arm_configs(node: object) -> list[dict]:
    """Every controller dict below ``node`` that drives an end-effector pose (OSC / IK types)."""
    found: list[dict] = []
    if isinstance(node, dict):
        kind = node.get("type")
        if isinstance(kind, str) and any(marker in kind.upper() for marker in _POSE_CONTROLLER_MARKERS):
            found.append(node)
        for value in node.values():
            if isinstance(value, (dict, list)):
                found.extend(_arm_configs(value))
    elif isinstance(node, list):
        for value in node:
            found.extend(_arm_configs(value))
    return found


def controller_mode(env_args: dict | None) -> str:
    """``"absolute"``, ``"absolute_base"``, ``"delta"`` or ``"unknown"`` from robomimic ``env_args``.

    A pose controller without an explicit flag is delta (robosuite's default for OSC and IK).
    ``"absolute_base"``: robosuite 1.5 absolute input in the robot base frame (``input_ref_frame``
    other than ``"world"``), which does not match the world-frame eef observations.
    """
    if not env_args:
        return "unknown"
    configs = (env_args.get("env_kwargs") or {}).get("controller_configs")
    arms = _arm_configs(configs)
    if not arms:
        return "unknown"
    modes = set()
    for arm in arms:
        if "control_delta" in arm:
            modes.add("delta" if arm["control_delta"] else "absolute")
        elif "input_type" in arm:
            if str(arm["input_type"]).lower() != "absolute":
                modes.add("delta")
            else:
                # robosuite 1.5 defaults input_ref_frame to "base"
                modes.add("absolute" if str(arm.get("input_ref_frame", "base")).lower() == "world" else "absolute_base")
        else:
            modes.add("delta")
    for mode in ("delta", "absolute_base"):
        if mode in modes:
            return mode
    return "absolute"
