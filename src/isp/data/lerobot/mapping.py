"""Which LeRobot features hold ISP's inputs, and how their orientations are written.

A mapping names, for each of our inputs, a feature or a column range of one
(``"observation.state[3:7]"``, Python slice syntax, end exclusive):

==========  ====================================================================================
image       the wrist camera: a video feature (H, W, 3)
eef_pos     (3,) end-effector position in one fixed world frame
eef_rot     end-effector orientation in that frame, written as ``rotation`` (below)
gripper     (2,) finger positions, or (1,) opening width ``w`` -> (w / 2, -w / 2), the two fingers
            of a symmetric parallel gripper as robosuite reports them
action      absolute target ``[position (3), orientation (k, as action_rotation), gripper (1)]``
==========  ====================================================================================

Orientation formats (stated, never guessed): ``quat_xyzw``, ``quat_wxyz``, ``rotvec`` (axis *
angle, radians), ``rot6d`` (first two COLUMNS of R, ISP's convention), ``rot6d_rows`` (first two
rows, the published ISP code's dataset convention), ``matrix`` (9, row-major) and ``euler_<seq>``
(radians, scipy's convention: ``euler_xyz`` extrinsic, ``euler_XYZ`` intrinsic).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from isp.errors import ConfigError
from isp.geometry.rotations import quat_to_matrix, rot6d_to_matrix, rotvec_to_matrix

INPUTS = ("image", "eef_pos", "eef_rot", "gripper", "action")
FIXED_WIDTH = {"eef_pos": (3,), "gripper": (1, 2)}
ROTATION_WIDTH = {"quat_xyzw": 4, "quat_wxyz": 4, "rotvec": 3, "rot6d": 6, "rot6d_rows": 6, "matrix": 9}
EULER = re.compile(r"^euler_([xyz]{3}|[XYZ]{3})$")
SPEC = re.compile(r"^(?P<name>[^\[\]]+?)(?:\[(?P<start>\d*):(?P<stop>\d*)\])?$")


def rotation_width(fmt: str) -> int:
    """Number of values of one orientation in format ``fmt``; unknown formats raise ConfigError."""
    if fmt in ROTATION_WIDTH:
        return ROTATION_WIDTH[fmt]
    match = EULER.match(fmt)
    if match and match[1][0] != match[1][1] and match[1][1] != match[1][2]:  # scipy: no axis twice in a row
        return 3
    known = ", ".join([*ROTATION_WIDTH, "euler_<seq> (e.g. euler_xyz, euler_ZYX)"])
    raise ConfigError(f"orientation format {fmt!r} is not one of {known}")


def rotation_to_matrix(values: np.ndarray, fmt: str) -> np.ndarray:
    """(L, k) orientations in format ``fmt`` -> (L, 3, 3) float64 rotation matrices."""
    values = np.asarray(values, np.float64)
    if fmt == "quat_xyzw":
        return quat_to_matrix(values)
    if fmt == "quat_wxyz":
        return quat_to_matrix(values[:, [1, 2, 3, 0]])
    if fmt == "rotvec":
        return rotvec_to_matrix(values)
    if fmt == "rot6d":
        return rot6d_to_matrix(values)
    if fmt == "rot6d_rows":
        return np.swapaxes(rot6d_to_matrix(values), -1, -2)
    if fmt == "matrix":
        return values.reshape(-1, 3, 3)
    rotation_width(fmt)
    return Rotation.from_euler(fmt[len("euler_") :], values).as_matrix()


def rotation_problem(values: np.ndarray, fmt: str, tolerance: float) -> tuple[int, str] | None:
    """(first bad step, what is wrong) for values that are no valid orientation, or None.

    Quaternions must have unit norm; 6-D columns/rows must be orthonormal; matrices must be rotations.
    Rotation vectors and Euler angles are always valid.
    """
    values = np.asarray(values, np.float64)
    if fmt.startswith("quat"):
        err = np.abs(np.linalg.norm(values, axis=1) - 1)
        what = "non-unit quaternion"
    elif fmt.startswith("rot6d"):
        a, b = values[:, :3], values[:, 3:]
        err = np.max(
            np.stack(
                [np.abs(np.linalg.norm(a, axis=1) - 1), np.abs(np.linalg.norm(b, axis=1) - 1), np.abs((a * b).sum(1))]
            ),
            0,
        )
        what = "6-D rotation whose two vectors are not orthonormal"
    elif fmt == "matrix":
        m = values.reshape(-1, 3, 3)
        err = np.abs(m @ np.swapaxes(m, 1, 2) - np.eye(3)).reshape(len(m), -1).max(1) + np.abs(np.linalg.det(m) - 1)
        what = "matrix that is not a rotation"
    else:
        return None
    bad = err > tolerance
    if not bad.any():
        return None
    step = int(np.flatnonzero(bad)[0])
    return step, f"{what} at step {step} (error {err[step]:.3g}, tolerance {tolerance})"


@dataclass(frozen=True)
class Column:
    """One mapped input: ``feature`` and the column range ``[start, stop)`` (None = all columns)."""

    feature: str
    start: int | None = None
    stop: int | None = None

    @classmethod
    def parse(cls, spec: str, ours: str) -> Column:
        match = SPEC.match(spec.strip())
        if not match:
            raise ConfigError(f"data.lerobot_features[{ours!r}] = {spec!r}: expected FEATURE or FEATURE[START:STOP]")
        to_int = lambda s: int(s) if s else None  # noqa: E731
        return cls(match["name"].strip(), to_int(match["start"]), to_int(match["stop"]))

    def width(self, shape: tuple[int, ...]) -> int:
        """Columns selected from a feature of per-frame ``shape``."""
        return len(range(shape[0])[self.start : self.stop]) if shape else 0

    def take(self, values: np.ndarray) -> np.ndarray:
        """(L, d) feature values -> (L, width) selected columns."""
        return values[:, self.start : self.stop]

    def __str__(self) -> str:
        if self.start is None and self.stop is None:
            return self.feature
        return f"{self.feature}[{'' if self.start is None else self.start}:{'' if self.stop is None else self.stop}]"


@dataclass(frozen=True)
class FeatureMapping:
    """Our inputs -> LeRobot columns, and the orientation formats of ``eef_rot`` and ``action``."""

    columns: dict[str, Column]
    rotation: str
    action_rotation: str

    @classmethod
    def from_settings(cls, features: dict[str, str], rotation: str, action_rotation: str) -> FeatureMapping:
        """Validate ``data.lerobot_features`` / ``lerobot_rotation`` / ``lerobot_action_rotation``."""
        missing = [k for k in INPUTS if k not in features]
        unknown = sorted(set(features) - set(INPUTS))
        if missing or unknown:
            raise ConfigError(
                f"data.lerobot_features must map exactly {list(INPUTS)}; missing {missing}, unknown {unknown} "
                "(ISP needs the wrist image, the end-effector pose, the gripper and absolute pose actions)"
            )
        for name, fmt in (("lerobot_rotation", rotation), ("lerobot_action_rotation", action_rotation)):
            if not fmt:
                raise ConfigError(
                    f"data.{name} is not set: state the orientation format (never guessed): {', '.join(ROTATION_WIDTH)}, euler_<seq>"
                )
            rotation_width(fmt)
        return cls({k: Column.parse(str(features[k]), k) for k in INPUTS}, rotation, action_rotation)

    def expected_width(self, ours: str) -> tuple[int, ...] | None:
        """Allowed column counts of an input (None for the image)."""
        if ours == "eef_rot":
            return (rotation_width(self.rotation),)
        if ours == "action":
            return (3 + rotation_width(self.action_rotation) + 1,)
        return FIXED_WIDTH.get(ours)

    def to_settings(self) -> dict:
        """The DataConfig fields that rebuild this mapping."""
        return {
            "lerobot_features": {k: str(c) for k, c in self.columns.items()},
            "lerobot_rotation": self.rotation,
            "lerobot_action_rotation": self.action_rotation,
        }
