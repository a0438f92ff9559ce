"""The skills that the scripted experts share: grasp, carry and release (:class:`PrimitiveExpert`),
and picking and placing cubes (:class:`CubeExpert`) and nuts (:class:`NutExpert`).

Grasp yaw is chosen by the object's symmetry: of the yaws that grasp the object equivalently
(every 90 degrees for a cube or the square peg, every 180 for a nut handle or a box) the one nearest
the gripper's current yaw, so the wrist never turns more than 45 (or 90) degrees.
"""

from __future__ import annotations

from collections.abc import Callable, Generator, Iterator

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

    def servo(
        self, pos: np.ndarray, rot: np.ndarray, gripper: float, iterations: int = 2, settle: int = 2
    ) -> Iterator[Move]:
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
        self,
        body: str,
        goal: np.ndarray,
        goal_yaw: float | None = None,
        order: int = 0,
        speed: float = 1.0,
        settle: int = 2,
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

    def place(
        self, body: str, goal: np.ndarray, goal_yaw: float | None, order: int, hover: float, carry_z: float
    ) -> Iterator[Move]:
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
