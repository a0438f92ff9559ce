"""Scripted expert of Pick Place D0: milk, bread, cereal and can into their compartments."""

from __future__ import annotations

from collections.abc import Iterator
from typing import ClassVar

import mujoco
import numpy as np

from isp.sim.experts.base import CLOSE, OPEN, Move, gripper_yaw, wrap
from isp.sim.experts.primitives import PrimitiveExpert, _axis_rotation


class PickPlaceExpert(PrimitiveExpert):
    """Each of milk, bread, cereal and can from the left bin into its compartment of the right bin,
    the highest object first. Objects are boxes here (a can's box is its bounding box); the fingers
    close across the box's narrower horizontal side, a few centimetres below its top.

    The hand is 20 cm wide along the finger axis and its underside is only 3 cm above the grip site,
    so for a low object (bread, can) near a bin wall or another object the grasp yaw is chosen, among
    the object's symmetric ones, so that the hand clears them (else the hand lands on the wall and
    the fingers close above the object). The hand travels above the other objects' tops (a carried
    cereal box knocks a standing milk carton over otherwise). Far from the base an upright hand
    stretches the elbow through its straight (singular) pose, where it locks against its joint limit
    and the hand can no longer be pulled back: a compartment's far centre is replaced by a nearer
    point of it and the hand leans outward there, which brings the wrist towards the base."""

    # collision extents in the object frame (min corner, max corner), measured from the meshes
    BOXES: ClassVar[dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]]] = {
        "Milk": ((-0.02, -0.02, -0.061), (0.02, 0.02, 0.083)),
        "Bread": ((-0.024, -0.02, -0.023), (0.024, 0.02, 0.025)),
        "Cereal": ((-0.05, -0.015, -0.075), (0.05, 0.015, 0.075)),
        "Can": ((-0.025, -0.025, -0.04), (0.025, 0.025, 0.04)),
    }
    ROUND: ClassVar[frozenset[str]] = frozenset({"Can"})
    # the hand's collision mesh in the grip-site frame (x: finger axis, z: approach), min/max corner
    HAND = ((-0.1, -0.032, -0.123), (0.104, 0.032, -0.031))
    wall_clearance = 0.05  # m between a carried object's bottom and the bins' wall tops
    object_clearance = 0.03  # m between a carried object (or the fingertips) and other objects' tops
    finger_length = 0.01  # m the fingertips reach below the grip site
    min_grasp_depth = 0.012  # m below an object's top: the highest a grasp may be raised to clear the hand
    place_reach = 0.70  # m (horizontal, from the robot base) beyond which a goal is moved nearer
    place_margin = 0.015  # m between a placed object and its compartment's walls
    attempts = 2
    _initial_yaw = 0.0  # the gripper's yaw at reset (its wrist's neutral), set by reset()

    def corners(self, name: str) -> np.ndarray:
        """(8, 3) world corners of an object's box."""
        obj = self._object(name)
        pos, rot = self.body_pose(obj.root_body)
        lo, hi = self.BOXES[name]
        local = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        return pos + local @ rot.T

    def _object(self, name: str):
        return next(o for o in self.env.robosuite_env.objects if o.name == name)

    def obstacles(self, exclude: str) -> list[tuple[np.ndarray, np.ndarray]]:
        """World axis-aligned boxes (min (3,), max (3,)) of the bins' walls and of the objects other than ``exclude``."""
        model, data = self.sim.model, self.sim.data
        boxes = []
        bins = {model.body_name2id(name) for name in ("bin1", "bin2")}
        for geom in range(model.ngeom):
            if (
                model.geom_bodyid[geom] in bins
                and model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_BOX
                and (model.geom_contype[geom] or model.geom_conaffinity[geom])
            ):
                half = np.abs(data.geom_xmat[geom].reshape(3, 3)) @ model.geom_size[geom]
                boxes.append((data.geom_xpos[geom] - half, data.geom_xpos[geom] + half))
        for obj in self.env.robosuite_env.objects:
            if obj.name != exclude:
                corners = self.corners(obj.name)
                boxes.append((corners.min(0), corners.max(0)))
        return boxes

    def hand_overlap(self, point: np.ndarray, rot: np.ndarray, boxes: list[tuple[np.ndarray, np.ndarray]]) -> float:
        """How far (m) the hand's underside, with the grip site at ``point`` / ``rot``, is below the top of
        a box it is over (5 mm margin around the box); 0 when it clears them all."""
        lo, hi = self.HAND
        local = np.array([[x, y, hi[2]] for x in np.linspace(lo[0], hi[0], 9) for y in (lo[1], 0.0, hi[1])])
        points = point + local @ rot.T
        worst = 0.0
        for box_lo, box_hi in boxes:
            inside = np.all((points[:, :2] > box_lo[:2] - 0.005) & (points[:, :2] < box_hi[:2] + 0.005), axis=1)
            if inside.any():
                worst = max(worst, float(box_hi[2] - points[inside, 2].min()))
        return worst

    def locate(self, name: str) -> tuple[np.ndarray, float]:
        """Grasp point (centre of the box's top, a little down) and the gripper yaw: of the object's
        symmetric grasp yaws, the one whose hand clears the walls and other objects best (then the
        smallest wrist turn); raised (never above ``min_grasp_depth`` below the top) while the hand
        would still land on something."""
        obj = self._object(name)
        _, rot = self.body_pose(obj.root_body)
        corners = self.corners(name)
        lo, hi = np.asarray(self.BOXES[name][0]), np.asarray(self.BOXES[name][1])
        vertical = int(np.argmax(np.abs(rot[2])))  # the object axis closest to world z
        horizontal = [a for a in range(3) if a != vertical]
        extent = hi - lo
        narrow = min(horizontal, key=lambda a: extent[a])
        axis = rot[:, narrow]
        # fingers (site x, at yaw + 90 deg) along the narrow side
        yaw_fingers = float(np.arctan2(axis[1], axis[0])) - np.pi / 2
        order = 0 if name in self.ROUND else (4 if abs(extent[horizontal[0]] - extent[horizontal[1]]) < 0.01 else 2)
        top = corners[:, 2].max()
        depth = min(0.025, 0.5 * extent[vertical])
        centre = corners.mean(0)
        point = np.array([centre[0], centre[1], top - depth])
        reference = gripper_yaw(self.target[1])
        nearest = self.grasp_yaw(yaw_fingers, order, point)
        if order == 0:
            candidates = [reference + k * np.pi / 4 for k in (0, -1, 1, -2, 2)]
        elif order == 4:
            candidates = [nearest, nearest - np.pi / 2, nearest + np.pi / 2]
        else:  # turning the hand by 180 degrees leaves its footprint where it is
            candidates = [nearest]
        boxes = self.obstacles(name)

        def overlap(yaw: float) -> float:
            return self.hand_overlap(point, self.approach_rotation(point, yaw), boxes)

        # clearance first (to 5 mm), then the smaller turn from the current and from the initial yaw
        yaw = min(
            candidates,
            key=lambda y: (round(overlap(y) / 0.005), abs(y - reference) + 0.5 * abs(wrap(y - self._initial_yaw))),
        )
        raise_by = overlap(yaw)
        if raise_by > 0.0:
            point[2] = min(point[2] + raise_by + 0.003, top - self.min_grasp_depth)
        return point, yaw

    def reset(self) -> None:
        super().reset()
        self._initial_yaw = gripper_yaw(self._rot)

    def placed(self, index: int, name: str) -> bool:
        obj = self._object(name)
        return not self.env.robosuite_env.not_in_bin(self.body_pose(obj.root_body)[0], index)

    def compartment(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """(min (2,), max (2,)) xy of object ``index``'s quarter of the right bin (robosuite's ``not_in_bin``)."""
        env = self.env.robosuite_env
        low = np.array(env.bin2_pos[:2], dtype=np.float64)
        half = np.asarray(env.bin_size[:2], dtype=np.float64) / 2
        if index in (0, 2):
            low[0] -= half[0]
        if index < 2:
            low[1] -= half[1]
        return low, low + half

    def place_goal(self, index: int, name: str) -> np.ndarray:
        """(2,) where to put object ``index``: its compartment's centre, or, where that is beyond
        ``place_reach`` from the base, the point on the way to the compartment's nearest point (kept
        ``place_margin`` from its walls) that is ``place_reach`` away (or that nearest point)."""
        low, high = self.compartment(index)
        centre = (low + high) / 2
        base = self.body_pose(self.env.robosuite_env.robots[0].robot_model.root_body)[0][:2]
        if np.linalg.norm(centre - base) <= self.place_reach:
            return centre
        lo, hi = np.asarray(self.BOXES[name][0]), np.asarray(self.BOXES[name][1])
        margin = (
            0.01 + float(np.hypot(*np.maximum(-lo[:2], hi[:2]))) + self.place_margin
        )  # wall half-thickness + object radius
        nearest = np.clip(base, low + margin, high - margin)
        for t in np.linspace(0.0, 1.0, 21):
            goal = centre + t * (nearest - centre)
            if np.linalg.norm(goal - base) <= self.place_reach:
                return goal
        return nearest

    def carry_leaning(self, body: str, goal: np.ndarray, speed: float = 1.0, settle: int = 2) -> Iterator[Move]:
        """Move the grasped object's origin to ``goal`` (3,) keeping the hand's yaw, with the hand leaned
        outward by :meth:`tilt` at its goal (about the horizontal axis across the line to the base):
        far from the base that brings the wrist (20 cm above the grip site) back by up to 7 cm, where
        an upright hand would stretch the elbow through its straight pose into its joint limit.

        As :meth:`carry`: the hand-object offset is measured now and the command is shifted by the
        controller's current tracking error (at most ``max_correction``)."""
        obj_pos, _ = self.body_pose(body)
        hand_pos, hand_rot = self.env.eef_pose()
        cmd_pos, cmd_rot = self.target
        approach = cmd_rot[:, 2]
        axis = np.cross(approach, [0.0, 0.0, -1.0])
        upright = cmd_rot
        if np.linalg.norm(axis) > 1e-9:
            upright = _axis_rotation(axis, np.arccos(np.clip(-approach[2], -1.0, 1.0))) @ cmd_rot
        offset = obj_pos - hand_pos
        radial, _ = self._radial(goal - offset)
        lean = _axis_rotation(np.cross([0.0, 0.0, 1.0], [radial[0], radial[1], 0.0]), -self.tilt(goal - offset))
        rot = lean @ upright
        hand_goal = goal - rot @ hand_rot.T @ offset
        lag = cmd_pos - hand_pos
        lag *= min(1.0, self.max_correction / max(float(np.linalg.norm(lag)), 1e-9))
        yield Move(hand_goal + lag, rot, CLOSE, settle=settle, speed=speed)

    def obstacle_top(self, exclude: str) -> float:
        """The highest wall or other object's top (m)."""
        env = self.env.robosuite_env
        tops = [env.bin2_pos[2] + 0.1] + [self.corners(o.name)[:, 2].max() for o in env.objects if o.name != exclude]
        return float(max(tops))

    def plan(self) -> Iterator[Move]:
        env = self.env.robosuite_env
        names = [o.name for o in env.objects]
        wall_top = env.bin2_pos[2] + 0.1
        floor = env.bin2_pos[2] + 0.02
        tries = {name: 0 for name in names}
        while True:
            todo = [n for i, n in enumerate(names) if not self.placed(i, n) and tries[n] < self.attempts]
            if not todo:
                break
            name = max(todo, key=lambda n: self.corners(n)[:, 2].max())
            tries[name] += 1
            index = names.index(name)
            # over the object above everything else, then down onto it
            point, _ = self.locate(name)
            pos, rot = self.target
            transit = max(pos[2], self.obstacle_top(name) + self.object_clearance + self.finger_length)
            yield Move(np.array([point[0], point[1], transit]), rot, OPEN)
            yield from self.grasp(lambda name=name: self.locate(name), approach=0.06)
            if not self.holding():  # the last try closed on nothing
                continue
            obj = self._object(name)
            # carry height: the object's bottom clears the walls and the other objects
            hand, _ = self.env.eef_pose()
            below = hand[2] - self.corners(name)[:, 2].min()
            clear = max(wall_top + self.wall_clearance, self.obstacle_top(name) + self.object_clearance)
            carry_z = clear + below
            origin, _ = self.body_pose(obj.root_body)
            origin_above_bottom = origin[2] - self.corners(name)[:, 2].min()
            goal = np.array([*self.place_goal(index, name), floor + origin_above_bottom + 0.03])
            yield from self.lift_to(carry_z)
            above = goal.copy()
            above[2] = carry_z - below + origin_above_bottom
            yield from self.carry_leaning(obj.root_body, above)
            yield from self.wait_still()
            yield from self.carry_leaning(obj.root_body, goal, speed=0.6)
            pos, rot = self.target
            yield Move(pos, rot, OPEN, settle=self.open_steps)
            yield Move(np.array([pos[0], pos[1], carry_z]), rot, OPEN)
