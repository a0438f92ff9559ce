"""Scripted experts: plans of absolute gripper poses, interpolated into small steps.

An expert's :meth:`WaypointExpert.plan` is a generator of :class:`Move` targets. It reads the
simulator's (privileged) object poses when it is resumed, i.e. right after the previous move has
been executed, so every waypoint is computed from the scene as it is then. Each move is turned into
absolute (10,) actions by linear interpolation of the position and geodesic interpolation of the
rotation, at most ``max_step_m`` metres and ``max_step_rad`` radians per control step, followed by
``settle`` steps holding the target (for the controller to catch up or the gripper to close).

Orientation helpers use the grip site's frame: its z axis is the approach direction (down =
world -z) and the fingers close along its x axis. ``R_DOWN`` is that frame pointing down with the
fingers along world y; ``down(yaw) = Rz(yaw) @ R_DOWN``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from isp.sim.env import SimEnv, pose_to_action

OPEN, CLOSE = -1.0, 1.0
R_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def down(yaw: float) -> np.ndarray:
    """Gripper pointing down, turned by ``yaw`` about world z from ``R_DOWN``."""
    return rot_z(yaw) @ R_DOWN


def yaw_of(rotation: np.ndarray) -> float:
    """Yaw about world z of a rotation matrix's x axis projected on the table."""
    return float(np.arctan2(rotation[1, 0], rotation[0, 0]))


def gripper_yaw(rotation: np.ndarray) -> float:
    """Yaw of a (roughly downward) grip-site frame relative to ``R_DOWN``."""
    return yaw_of(rotation @ R_DOWN.T)


def wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def closest_symmetric_yaw(object_yaw: float, order: int, reference: float) -> float:
    """Of ``object_yaw + k 2 pi / order`` the one nearest ``reference``; order 0 = any yaw (-> reference)."""
    if order == 0:
        return reference
    period = 2 * np.pi / order
    return float(reference + (object_yaw - reference + period / 2) % period - period / 2)


def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def slerp_matrix(r0: np.ndarray, r1: np.ndarray, t: float) -> np.ndarray:
    """Geodesic interpolation r0 exp(t log(r0^T r1))."""
    rel = r0.T @ r1
    angle = np.arccos(np.clip((np.trace(rel) - 1) / 2, -1.0, 1.0))
    if angle < 1e-9:
        return r1.copy()
    axis = np.array([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]])
    norm = np.linalg.norm(axis)
    if norm < 1e-9:  # angle ~ pi: axis from the symmetric part
        sym = (rel + np.eye(3)) / 2
        axis = sym[:, int(np.argmax(np.diag(sym)))]
        norm = np.linalg.norm(axis)
    axis = axis / norm
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = t * angle
    return r0 @ (np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * (k @ k))


def rotation_angle(r0: np.ndarray, r1: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(r0.T @ r1) - 1) / 2, -1.0, 1.0)))


@dataclass
class Move:
    """Go to ``pos`` (3,) / ``rot`` (3, 3) with the gripper command ``gripper``, then hold ``settle`` steps.

    ``speed`` scales the step limits (0.5 = half as fast, for careful insertions)."""

    pos: np.ndarray
    rot: np.ndarray
    gripper: float
    settle: int = 0
    speed: float = 1.0


class WaypointExpert:
    """Base class: subclasses implement :meth:`plan`; :meth:`act` returns one (10,) action per step."""

    max_step_m = 0.015
    max_step_rad = 0.08

    def __init__(self, env: SimEnv):
        self.env = env
        self.sim = env.robosuite_env.sim
        self._queue: deque[np.ndarray] = deque()
        self._plan: Iterator[Move] | None = None
        self._pos = self._rot = None
        self._gripper = OPEN
        self.finished = False

    # -------------------------------------------------------------- scene access
    def body_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        body = self.sim.model.body_name2id(name)
        return np.array(self.sim.data.body_xpos[body]), quat_wxyz_to_matrix(np.array(self.sim.data.body_xquat[body]))

    def site_pos(self, name: str) -> np.ndarray:
        return np.array(self.sim.data.site_xpos[self.sim.model.site_name2id(name)])

    def site_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        site = self.sim.model.site_name2id(name)
        return np.array(self.sim.data.site_xpos[site]), np.array(self.sim.data.site_xmat[site]).reshape(3, 3)

    @property
    def gripper_command(self) -> float:
        """The gripper command of the current move (``OPEN`` or ``CLOSE``)."""
        return self._gripper

    @property
    def target(self) -> tuple[np.ndarray, np.ndarray]:
        """The last commanded pose (position, rotation)."""
        return self._pos.copy(), self._rot.copy()

    # -------------------------------------------------------------- plan execution
    def reset(self) -> None:
        """Call after ``env.reset``: start the plan from the current grip-site pose."""
        self._pos, self._rot = self.env.eef_pose()
        self._gripper = OPEN
        self._queue.clear()
        self._plan = self.plan()
        self.finished = False

    def plan(self) -> Iterator[Move]:
        raise NotImplementedError

    def act(self, frame: dict | None = None) -> np.ndarray:
        """The next (10,) action; once the plan is exhausted, hold the last target."""
        while not self._queue and not self.finished:
            move = next(self._plan, None)
            if move is None:
                self.finished = True
                break
            self._queue.extend(self._interpolate(move))
        if self._queue:
            return self._queue.popleft()
        return pose_to_action(self._pos, self._rot, self._gripper)

    def _interpolate(self, move: Move) -> list[np.ndarray]:
        pos1, rot1 = np.asarray(move.pos, dtype=np.float64), np.asarray(move.rot, dtype=np.float64)
        dist = float(np.linalg.norm(pos1 - self._pos))
        angle = rotation_angle(self._rot, rot1)
        n = max(
            1, int(np.ceil(max(dist / (self.max_step_m * move.speed), angle / (self.max_step_rad * move.speed)) - 1e-9))
        )
        pos0, rot0 = self._pos, self._rot
        self._gripper = move.gripper
        actions = [
            pose_to_action(pos0 + (pos1 - pos0) * (i / n), slerp_matrix(rot0, rot1, i / n), move.gripper)
            for i in range(1, n + 1)
        ]
        actions += [actions[-1]] * move.settle
        self._pos, self._rot = pos1, rot1
        return actions
