"""Scripted experts of the first-tier tasks, built from grasp / carry / release primitives.

Grasp yaw is chosen by the object's symmetry: of the yaws that grasp the object equivalently
(every 90 degrees for a cube or the square peg, every 180 for a nut handle or a box) the one nearest
the gripper's current yaw, so the wrist never turns more than 45 (or 90) degrees.
"""

from __future__ import annotations

from collections.abc import Callable, Generator, Iterator
from typing import ClassVar

import mujoco
import numpy as np

from isp.sim.experts.base import (
    CLOSE,
    OPEN,
    Move,
    WaypointExpert,
    closest_symmetric_yaw,
    down,
    gripper_yaw,
    rot_z,
    wrap,
    yaw_of,
)


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


class PrimitiveExpert(WaypointExpert):
    """Grasp, carry (a rigid turn about z plus a translation of hand and object) and release."""

    approach = 0.08  # m above a grasp point before descending
    close_steps = 15
    open_steps = 8

    def wait_still(self, max_steps: int = 30, tol: float = 0.001, still_steps: int = 2) -> Iterator[Move]:
        """Hold the command until the grip site moves less than ``tol`` metres per step for
        ``still_steps`` steps in a row (the OSC controller lags a moving target by several centimetres
        and overshoots a little: one still step can be the turning point of an overshoot)."""
        previous, _ = self.env.eef_pose()
        still = 0
        for _ in range(max_steps):
            pos, rot = self.target
            yield Move(pos, rot, self._gripper)
            current, _ = self.env.eef_pose()
            still = still + 1 if np.linalg.norm(current - previous) < tol else 0
            if still >= still_steps:
                return
            previous = current

    max_correction = 0.04  # m

    def servo(self, pos: np.ndarray, rot: np.ndarray, gripper: float, iterations: int = 2, settle: int = 2) -> Iterator[Move]:
        """Correct the command by the measured horizontal tracking error until the grip site itself is
        over ``pos`` (height is left to the command: contacts make the vertical error meaningless)."""
        for _ in range(iterations):
            yield from self.wait_still()
            actual, _ = self.env.eef_pose()
            error = pos - actual
            error[2] = 0.0
            if np.linalg.norm(error) < 0.002:
                return
            # a tracking error, not a wrong target: never correct by more than max_correction
            error *= min(1.0, self.max_correction / float(np.linalg.norm(error)))
            yield Move(self.target[0] + error, rot, gripper, settle=settle)

    def opening(self) -> float:
        q = self.env.last_obs["robot0_gripper_qpos"]
        return float(q[0] - q[1])

    def holding(self) -> bool:
        """Commanded closed and the fingers stopped between fully closed and open: something is
        between them (fingers still re-opening after a missed grasp are not a grip)."""
        return self._gripper == CLOSE and self.empty_grip < self.opening() < self.open_grip

    def wait_fingers(self, max_steps: int = 20) -> Iterator[Move]:
        """Hold the pose until the fingers stop moving."""
        previous = self.opening()
        for _ in range(max_steps):
            pos, rot = self.target
            yield Move(pos, rot, self._gripper)
            if abs(self.opening() - previous) < 2e-4:
                return
            previous = self.opening()

    empty_grip = 0.006  # finger opening (m) below which the hand has closed on nothing
    open_grip = 0.07  # and above which it has not closed at all
    grasp_tries = 3

    def grasp(self, locate: Callable[[], tuple[np.ndarray, float]], approach: float | None = None) -> Iterator[Move]:
        """Go above the grasp point, look again (the object may still have been settling), servo
        onto it, descend, close; open, back off and try again while the hand closed on nothing.

        ``locate() -> (grasp point (3,), gripper yaw)`` reads the scene when called."""
        height = self.approach if approach is None else approach
        for _ in range(self.grasp_tries):
            pos, yaw = locate()
            yield Move(pos + [0.0, 0.0, height], self.approach_rotation(pos, yaw), OPEN)
            pos, yaw = locate()
            rot = self.approach_rotation(pos, yaw)
            yield Move(pos + [0.0, 0.0, height], rot, OPEN)
            yield from self.servo(pos + [0.0, 0.0, height], rot, OPEN)
            offset = self.target[0] - (pos + [0.0, 0.0, height])
            offset[2] = 0.0
            yield Move(pos + offset, rot, OPEN, speed=0.5)
            yield from self.servo(pos, rot, OPEN, iterations=1)
            yield from self.wait_still()
            if (yield from self.close_or_back_off(rot, height)):
                return

    def close_or_back_off(self, rot: np.ndarray, height: float) -> Generator[Move, None, bool]:
        """Close the hand where it is; if it holds nothing, open it and back off ``height`` upwards.
        Returns (as the generator's value) whether it holds something."""
        yield Move(self.target[0], rot, CLOSE, settle=self.close_steps)
        yield from self.wait_fingers()
        if self.holding():
            return True
        yield Move(self.target[0], rot, OPEN, settle=4)
        yield Move(self.target[0] + [0.0, 0.0, height], rot, OPEN)
        return False

    def settle_over(self, pos: np.ndarray, rot: np.ndarray, tol: float, iterations: int = 3) -> Iterator[Move]:
        """Wait until the grip site moves less than ``tol`` metres per step for 4 steps, then correct
        the command by the horizontal error left (the arm's steady error; measured while it still swayed,
        the correction would be wrong), up to ``iterations`` times while it exceeds 2 mm."""
        for _ in range(iterations):
            yield from self.wait_still(max_steps=40, tol=tol, still_steps=4)
            error = pos - self.env.eef_pose()[0]
            error[2] = 0.0
            if np.linalg.norm(error) < 0.002:
                return
            error *= min(1.0, self.max_correction / float(np.linalg.norm(error)))
            yield Move(self.target[0] + error, rot, OPEN, settle=2)

    def grasp_still(
        self, locate: Callable[[], tuple[np.ndarray, float]], approach: float, transit_z: float, tol: float = 0.0005
    ) -> Iterator[Move]:
        """As :meth:`grasp`, servoing only once the arm is still: over the grasp point at ``transit_z``,
        slowly down to ``approach`` above it (:meth:`settle_over`), slowly onto it keeping the
        correction, :meth:`settle_over` again, close. Near the robot's base the arm sways for a while
        after each move, and a correction measured then sends the hand off a small object."""
        for _ in range(self.grasp_tries):
            pos, yaw = locate()
            rot = self.approach_rotation(pos, yaw)
            above = pos + [0.0, 0.0, approach]
            yield Move(np.array([pos[0], pos[1], transit_z]), rot, OPEN)
            yield Move(above, rot, OPEN, speed=0.5)
            yield from self.settle_over(above, rot, tol)
            offset = self.target[0] - above
            pos, yaw = locate()
            rot = self.approach_rotation(pos, yaw)
            yield Move(pos + offset, rot, OPEN, speed=0.3)
            yield from self.settle_over(pos, rot, tol)
            if (yield from self.close_or_back_off(rot, approach)):
                return

    def lift_to(self, z: float, settle: int = 2, speed: float = 1.0) -> Iterator[Move]:
        pos, rot = self.target
        yield Move(np.array([pos[0], pos[1], z]), rot, self._gripper, settle=settle, speed=speed)

    # far from the robot base a vertical hand cannot reach the table: lean it outward
    tilt_start = 0.62  # m from the base (horizontally) where leaning starts
    tilt_gain = 2.0  # rad per m beyond tilt_start
    max_tilt = 0.35  # rad

    def _radial(self, pos: np.ndarray) -> tuple[np.ndarray, float]:
        base = self.body_pose(self.env.robosuite_env.robots[0].robot_model.root_body)[0]
        radial = np.asarray(pos[:2]) - base[:2]
        distance = float(np.linalg.norm(radial))
        return radial / max(distance, 1e-9), distance

    def tilt(self, pos: np.ndarray) -> float:
        return float(np.clip((self._radial(pos)[1] - self.tilt_start) * self.tilt_gain, 0.0, self.max_tilt))

    # turn the wrist as little as possible (False), or keep it near its neutral yaw (True) so that
    # plans with several grasps and turns never drive the last joint into its limit
    keep_wrist_neutral = False

    def grasp_yaw(self, object_yaw: float, order: int, pos: np.ndarray | None = None) -> float:
        """The symmetric grasp yaw nearest the gripper's current yaw (or its neutral yaw, 0)."""
        reference = 0.0 if self.keep_wrist_neutral else gripper_yaw(self.target[1])
        return closest_symmetric_yaw(object_yaw, order, reference)

    def approach_rotation(self, pos: np.ndarray, yaw: float) -> np.ndarray:
        """``down(yaw)`` leaned outward about the finger axis by :meth:`tilt` at ``pos``."""
        rot = down(yaw)
        angle = self.tilt(pos)
        if angle == 0.0:
            return rot
        radial, _ = self._radial(pos)
        finger = rot[:, 0]
        if abs(finger[:2] @ radial) > 0.5:  # leaning about this axis would not move the hand outward
            return rot
        best = rot
        for sign in (1.0, -1.0):
            candidate = _axis_rotation(finger, sign * angle) @ rot
            if candidate[:2, 2] @ radial > best[:2, 2] @ radial:  # approach axis leaning away from the base
                best = candidate
        return best

    def carry(
        self, body: str, goal: np.ndarray, goal_yaw: float | None = None, order: int = 0, speed: float = 1.0, settle: int = 2
    ) -> Iterator[Move]:
        """Move the grasped object's origin to ``goal`` (3,) with its yaw at ``goal_yaw`` modulo
        2 pi / order (None or order 0: keep the yaw), by turning hand and object together about z.

        The hand-object offset is measured now (after any slip in the grasp); the commanded pose is
        shifted by the controller's current tracking error so the object, not the command, lands."""
        obj_pos, obj_rot = self.body_pose(body)
        hand_pos, _ = self.env.eef_pose()
        cmd_pos, cmd_rot = self.target
        obj_yaw = yaw_of(obj_rot)
        if self.keep_wrist_neutral and (goal_yaw is not None or order == 0):
            # of the equivalent turns (at most 100 degrees; any for a round object) the one that leaves
            # the hand nearest the robot (reach) and its wrist nearest its neutral yaw (joint limits)
            if order == 0:
                turns = list(np.radians(np.linspace(-100, 100, 21)))
            else:
                nearest = closest_symmetric_yaw(goal_yaw, order, obj_yaw) - obj_yaw
                turns = [nearest + 2 * np.pi * k / order for k in range(-order, order + 1)]
                turns = [t for t in turns if abs(t) <= np.radians(100)]
            hand_yaw = gripper_yaw(cmd_rot)

            def cost(t: float) -> float:
                return self._radial(goal + rot_z(t) @ (hand_pos - obj_pos))[1] + 0.1 * abs(hand_yaw + t)

            turn = min(turns, key=cost)
        elif goal_yaw is None or order == 0:
            turn = 0.0
        else:
            turn = closest_symmetric_yaw(goal_yaw, order, obj_yaw) - obj_yaw
        rz = rot_z(turn)
        hand_goal = goal + rz @ (hand_pos - obj_pos)
        lag = cmd_pos - hand_pos
        lag *= min(1.0, self.max_correction / max(float(np.linalg.norm(lag)), 1e-9))
        yield Move(hand_goal + lag, rz @ cmd_rot, CLOSE, settle=settle, speed=speed)

    def release(self, retreat: float = 0.06) -> Iterator[Move]:
        pos, rot = self.target
        yield Move(pos, rot, OPEN, settle=self.open_steps)
        yield Move(pos + [0.0, 0.0, retreat], rot, OPEN, settle=2)

    def place(self, body: str, goal: np.ndarray, goal_yaw: float | None, order: int, hover: float, carry_z: float) -> Iterator[Move]:
        """Lift to ``carry_z``, go over ``goal`` at ``hover`` above it, refine, descend slowly, release."""
        yield from self.lift_to(carry_z)
        above = goal + [0.0, 0.0, hover]
        yield from self.carry(body, above, goal_yaw, order)
        yield from self.wait_still()
        yield from self.carry(body, above, goal_yaw, order, speed=0.5)  # correct the residual error
        yield from self.wait_still()
        yield from self.carry(body, goal, goal_yaw, order, settle=3, speed=0.4)
        yield from self.release()


# ---------------------------------------------------------------- cubes


class CubeExpert(PrimitiveExpert):
    def cube(self, name: str) -> tuple[np.ndarray, float, float]:
        """(centre (3,), yaw, half size) of a cube object of the environment."""
        obj = getattr(self.env.robosuite_env, name)
        pos, rot = self.body_pose(obj.root_body)
        return pos, yaw_of(rot), float(obj.size[2])

    def pick_cube(self, name: str) -> Iterator[Move]:
        def locate() -> tuple[np.ndarray, float]:
            pos, yaw, half = self.cube(name)
            point = pos - [0.0, 0.0, 0.25 * half]
            return point, self.grasp_yaw(yaw, 4, point)

        yield from self.grasp(locate)

    def stack_on(self, top: str, bottom: str, carry_z: float) -> Iterator[Move]:
        yield from self.pick_cube(top)
        _, _, top_half = self.cube(top)
        bottom_pos, bottom_yaw, bottom_half = self.cube(bottom)
        root = getattr(self.env.robosuite_env, top).root_body
        goal = bottom_pos + [0.0, 0.0, bottom_half + top_half + 0.006]
        yield from self.place(root, goal, bottom_yaw, 4, hover=0.03, carry_z=carry_z)


class LiftExpert(CubeExpert):
    def plan(self) -> Iterator[Move]:
        yield from self.pick_cube("cube")
        yield from self.lift_to(self.cube("cube")[0][2] + 0.15, settle=40)


class StackExpert(CubeExpert):
    def plan(self) -> Iterator[Move]:
        yield from self.stack_on("cubeA", "cubeB", carry_z=0.95)
        yield from self.lift_to(self.target[0][2] + 0.05, settle=20)


class StackThreeExpert(CubeExpert):
    def plan(self) -> Iterator[Move]:
        yield from self.stack_on("cubeA", "cubeB", carry_z=0.95)
        yield from self.stack_on("cubeC", "cubeA", carry_z=1.0)
        yield from self.lift_to(self.target[0][2] + 0.05, settle=20)


# ---------------------------------------------------------------- nuts


class NutExpert(PrimitiveExpert):
    """Grasp a nut by its handle (fingers across the handle bar), drop it over its peg."""

    handle_shift = 0.01  # m along the handle, away from the ring
    keep_wrist_neutral = True

    def pick_nut(self, nut) -> Iterator[Move]:
        def locate() -> tuple[np.ndarray, float]:
            _, rot = self.body_pose(nut.root_body)
            # a little outward along the handle, so the fingers clear the nut's ring
            point = self.site_pos(f"{nut.name}_handle_site") + self.handle_shift * rot[:, 0]
            return point, self.grasp_yaw(yaw_of(rot), 2, point)

        yield from self.grasp(locate)

    def nut_on_peg(self, nut, peg: str, order: int) -> Iterator[Move]:
        yield from self.pick_nut(nut)
        peg_pos, peg_rot = self.body_pose(peg)
        goal = np.array([peg_pos[0], peg_pos[1], self.env.robosuite_env.table_offset[2] + 0.04])
        yield from self.place(nut.root_body, goal, yaw_of(peg_rot), order, hover=0.16, carry_z=1.05)


class SquareExpert(NutExpert):
    def plan(self) -> Iterator[Move]:
        env = self.env.robosuite_env
        yield from self.nut_on_peg(env.nuts[0], "peg1", 4)
        yield from self.lift_to(self.target[0][2] + 0.05, settle=20)


class NutAssemblyExpert(NutExpert):
    def plan(self) -> Iterator[Move]:
        env = self.env.robosuite_env
        yield from self.nut_on_peg(env.nuts[0], "peg1", 4)
        yield from self.nut_on_peg(env.nuts[1], "peg2", 0)
        yield from self.lift_to(self.target[0][2] + 0.05, settle=20)


# ---------------------------------------------------------------- pick and place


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
            if model.geom_bodyid[geom] in bins and model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_BOX and (model.geom_contype[geom] or model.geom_conaffinity[geom]):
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
        yaw = min(candidates, key=lambda y: (round(overlap(y) / 0.005), abs(y - reference) + 0.5 * abs(wrap(y - self._initial_yaw))))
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
        margin = 0.01 + float(np.hypot(*np.maximum(-lo[:2], hi[:2]))) + self.place_margin  # wall half-thickness + object radius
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
