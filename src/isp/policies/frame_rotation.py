"""The robot's world frame re-expressed by a fixed rotation g: a robot mounted in another orientation.

:class:`FrameRotatedAgent` wraps any closed-loop agent. The agent sees every pose in the rotated
frame, about the policy's workspace centre c (the point about which its normaliser and its
equivariance act)::

    p' = c + g (p - c),   R' = g R          (image and gripper opening unchanged: the camera is on the wrist)

and every action it returns, ``[p', R' e0, R' e1, gripper]``, is mapped back before the controller::

    p = c + g^T (p' - c),  R = g^T R'

The simulator is untouched. For g in an ISP policy's symmetry group H the executed trajectory is
the unrotated one: exactly when the diffusion noise is rotated with g too (an orthogonal map, so
its law is unchanged), in distribution otherwise. A Diffusion Policy need not be invariant.

Rotation specs (:func:`parse_frame_rotation`):
    ``z:90``            90 degrees about world z
    ``x:30,z:45``       30 about x, then 45 about z (applied in the order written: g = Rz Rx)
    ``quat:x,y,z,w``    a quaternion, xyzw (normalised)
    ``i60:K``           element K (0-59, 0 = identity) of the icosahedral group I60 that ISP-SO(3) uses
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from urllib.parse import quote

import numpy as np
import torch

from isp.errors import ConfigError
from isp.geometry.actions import rotate_action, rotate_observation
from isp.geometry.groups import icosahedral_group
from isp.geometry.rotations import quat_to_matrix

_AXES = {"x": 0, "y": 1, "z": 2}


def axis_rotation(axis: str, degrees: float) -> np.ndarray:
    """(3, 3) rotation by ``degrees`` about world axis ``"x" | "y" | "z"``."""
    i = _AXES[axis]
    j, k = (i + 1) % 3, (i + 2) % 3
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    g = np.eye(3)
    g[j, j], g[j, k], g[k, j], g[k, k] = c, -s, s, c
    return g


def parse_frame_rotation(spec: str) -> np.ndarray:
    """A rotation spec (see the module docstring) -> (3, 3) float64 rotation matrix."""
    text = spec.strip().lower()

    def fail(why: str) -> ConfigError:
        return ConfigError(
            f"frame rotation {spec!r}: {why}; expected e.g. 'z:90', 'x:30,z:45', 'quat:x,y,z,w' or 'i60:K'"
        )

    kind, _, rest = text.partition(":")
    if not rest:
        raise fail("missing ':'")
    if kind == "quat":
        try:
            q = np.array([float(v) for v in rest.split(",")])
        except ValueError:
            raise fail("the quaternion must be 4 numbers") from None
        if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-9:
            raise fail("the quaternion must be 4 finite numbers, not all zero")
        return quat_to_matrix(q / np.linalg.norm(q))
    if kind == "i60":
        if not rest.isdigit() or not 0 <= int(rest) < 60:
            raise fail("the I60 element index must be an integer 0-59")
        return icosahedral_group()[int(rest)].numpy()
    g = np.eye(3)
    for part in text.split(","):
        axis, _, degrees = part.partition(":")
        if axis.strip() not in _AXES:
            raise fail(f"unknown axis {axis.strip()!r}")
        try:
            angle = float(degrees)
        except ValueError:
            raise fail(f"{degrees!r} is not an angle in degrees") from None
        if not math.isfinite(angle):
            raise fail("the angles must be finite numbers of degrees")
        g = axis_rotation(axis.strip(), angle) @ g
    return g


def check_rotation(g: np.ndarray, what: str = "frame rotation") -> np.ndarray:
    g = np.asarray(g, dtype=np.float64)
    if g.shape != (3, 3) or not np.allclose(g.T @ g, np.eye(3), atol=1e-9) or np.linalg.det(g) < 0:
        raise ValueError(f"{what}: expected a (3, 3) rotation matrix, got shape {g.shape}")
    return g


def distance_to_group(g: np.ndarray, H: np.ndarray) -> float:
    """min over h in H (|H|, 3, 3) of max_ij |g - h|_ij: 0 up to rounding for g in H, growing with
    the angle to the nearest element otherwise."""
    return float(np.abs(np.asarray(H, dtype=np.float64) - g).reshape(len(H), -1).max(1).min())


def in_symmetry_group(g: np.ndarray, H: np.ndarray, tolerance: float = 1e-6) -> bool:
    """Whether the rotation g is an element of H (|H|, 3, 3), to ``tolerance`` per entry."""
    return distance_to_group(g, H) < tolerance


def rotate_frame(frame: dict[str, np.ndarray], g: np.ndarray, center: np.ndarray) -> dict[str, np.ndarray]:
    """A frame's eef pose re-expressed in the world frame rotated by g about ``center``; the other
    keys pass through."""
    pose = {k: torch.from_numpy(np.asarray(frame[k], dtype=np.float64)) for k in ("eef_pos", "eef_quat")}
    moved = rotate_observation(pose, torch.from_numpy(g), torch.from_numpy(center))
    return dict(frame, **{k: v.numpy() for k, v in moved.items()})


def rotate_actions(actions: np.ndarray, g: np.ndarray, center: np.ndarray) -> np.ndarray:
    """(k, 10) actions [p, R e0, R e1, gripper] -> the same actions rotated by g about ``center``."""
    a = torch.from_numpy(np.asarray(actions, dtype=np.float64))
    return rotate_action(a, torch.from_numpy(g), torch.from_numpy(center)).numpy()


class FrameRotatedAgent:
    """``agent`` driven in the world frame rotated by ``g`` about ``center`` (see the module docstring)."""

    def __init__(self, agent, g: np.ndarray, center: Sequence[float]):
        self.agent = agent
        self.g = check_rotation(g)
        self.center = np.asarray(center, dtype=np.float64).reshape(3).copy()

    def bind(self, env, seed: int) -> None:
        if hasattr(self.agent, "bind"):
            self.agent.bind(env, seed)

    def reset(self) -> None:
        self.agent.reset()

    def observe(self, frame: dict[str, np.ndarray]) -> None:
        if hasattr(self.agent, "observe"):
            self.agent.observe(rotate_frame(frame, self.g, self.center))

    def act(self, frame: dict[str, np.ndarray]) -> np.ndarray:
        chunk = np.asarray(self.agent.act(rotate_frame(frame, self.g, self.center)), dtype=np.float64)
        return rotate_actions(np.atleast_2d(chunk), self.g.T, self.center)


def canonical_rotation(text: str) -> str:
    """A rotation spec without spaces, in lower case: the form two spellings of one spec share."""
    return "".join(text.split()).lower()


def rotation_file_name(text: str) -> str:
    """A file-name form of a rotation spec, one per canonical spec: ``:`` as ``=``, any other
    character unsafe in a file name percent-encoded (``z:-45`` -> ``z=-45``, ``x:90,y:90`` -> ``x=90,y=90``)."""
    return quote(canonical_rotation(text), safe=",.+-").replace("%3A", "=")
