"""Scripted expert of HammerCleanup D1: open the drawer, put the hammer in, close the drawer.

Frames: the cabinet's yaw ``psi``; the drawer slides along the cabinet's y axis ``a = Rz(psi) e_y``
(pulled out along ``-a``, slide joint ``q <= 0``). The plan:

1. grasp the handle bar (fingers closing along ``a``, across the bar), pull along ``-a`` until the
   drawer is ``open_to`` out (re-grasping while it has not followed far enough), release, rise;
2. grasp the hammer by the middle of its handle (fingers along the head's axis, across the handle);
3. carry it over the exposed part of the drawer with the finger axis along the cabinet's x axis
   (so the hand, which is long along the finger axis, stays clear of the cabinet's roof), lower it
   onto the drawer's bottom, release, rise;
4. put the closed fingers against the outer side of the bar and push along ``+a`` past the closed
   position (the joint limit stops the drawer), which ends the episode on success.

The drawer skills (steps 1 and 4) are :class:`isp.sim.experts.cabinet.DrawerExpert`'s.
Near the robot's base a downward hand folds the elbow to its limit: there the hand leans towards the
base, and the grasped hammer is moved out from the base before it is lifted.
"""

from __future__ import annotations

from collections.abc import Generator, Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from isp.sim.experts.base import (
    CLOSE,
    Move,
    closest_symmetric_yaw,
    down,
    gripper_yaw,
    rot_z,
    wrap,
    yaw_of,
)
from isp.sim.experts.cabinet import (
    BOTTOM_TOP,
    INTERIOR_BACK,
    INTERIOR_FRONT,
    INTERIOR_HALF_WIDTH,
    ROOF_FRONT,
    WALL_TOP,
    DrawerExpert,
)


class HammerCleanupExpert(DrawerExpert):
    """Open the drawer by its handle, put the hammer in, push the drawer shut (see the module docstring)."""

    close_steps = 8  # then wait_fingers until they stop
    hammer_approach = 0.05  # m above the hammer's handle before descending onto it
    carry_z = 1.10  # hand height while carrying the hammer over the drawer's front (its top at 1.034)
    clear_radius = 0.42  # m from the robot's base (horizontally) before lifting the hammer high
    hammer_grip_lift = 0.004  # m above the hammer's origin (the handle's centre)
    release_gap = 0.006  # m between the hammer and the drawer's bottom when released
    hover = 0.12  # m above the drop point before the final, vertical descent
    hammer_tries = 3  # pick-and-place attempts (while the hammer slips or misses the drawer)
    steps_to_finish = 150  # about the steps that another pick and place and the close take

    # -------------------------------------------------------------- scene
    def hammer_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.body_pose(self.task.hammer.root_body)

    def wrist(self) -> float:
        """The arm's last joint (rad; range about +-2.9): the hand's yaw about its approach axis."""
        robot = self.task.robots[0]
        return float(self.sim.data.qpos[robot._ref_joint_pos_indexes[-1]])

    def grasp_yaw(self, object_yaw: float, order: int, pos: np.ndarray | None = None) -> float:
        """Of the symmetric grasp yaws, the one that brings the last joint nearest its centre: four grasps
        and a turn in one episode would otherwise drive it into its limit."""
        centre = gripper_yaw(self.env.eef_pose()[1]) + self.wrist()
        return closest_symmetric_yaw(object_yaw, order, centre)

    # near the robot's base a downward hand folds the elbow to its limit (and the hand meets the base):
    # lean the approach axis towards the base, so the wrist stands further out
    near_start = 0.42  # m from the base (horizontally) where leaning starts
    near_gain = 1.5  # rad per m nearer than near_start
    max_near_tilt = 0.3  # rad

    def approach_rotation(self, pos: np.ndarray, yaw: float) -> np.ndarray:
        radial, distance = self._radial(pos)
        angle = float(np.clip((self.near_start - distance) * self.near_gain, 0.0, self.max_near_tilt))
        rot = down(yaw)
        if angle == 0.0 or abs(rot[:2, 0] @ radial) > 0.5:  # leaning about the finger axis would not help
            return super().approach_rotation(pos, yaw)
        candidates = [Rotation.from_rotvec(sign * angle * rot[:, 0]).as_matrix() @ rot for sign in (1.0, -1.0)]
        return min(candidates, key=lambda r: r[:2, 2] @ radial)  # approach axis towards the base

    # -------------------------------------------------------------- hammer
    def pick_hammer(self) -> Iterator[Move]:
        """Grasp the middle of the handle, fingers along the head's axis (the hammer's x), across the
        handle (the head cannot be grasped: across it the handle is in the way, along it it is too long).
        The point is a little high: the fingertips reach about 1 cm below the grip site and the handle is
        1 mm above the table. The yaw is chosen once: later looks only follow the hammer (no flip to the
        other symmetric grasp)."""
        chosen: list[float] = []

        def locate() -> tuple[np.ndarray, float]:
            pos, rot = self.hammer_pose()
            yaw = yaw_of(rot) - np.pi / 2  # site x = Rz(yaw) e_y along the hammer's x
            chosen.append(closest_symmetric_yaw(yaw, 2, chosen[0]) if chosen else self.grasp_yaw(yaw, 2, pos))
            return pos + [0.0, 0.0, self.hammer_grip_lift], chosen[-1]

        yield from self.grasp(locate, approach=self.hammer_approach)

    def drop_point(self, turn: float) -> np.ndarray:
        """World goal of the hammer's origin after turning it by ``turn``: the centre of its footprint
        over the centre of the drawer's exposed inside, just above the bottom."""
        task = self.task
        q = task.drawer_qpos
        exposed_front, exposed_back = INTERIOR_FRONT, min(INTERIOR_BACK, ROOF_FRONT - q)
        centre_y = 0.5 * (exposed_front + exposed_back)
        pos, rot = self.drawer_frame()
        hammer = task.hammer
        half_thickness = hammer.head_halfsize  # the head is the hammer's thickest part (lying on its side)
        centre = pos + rot @ np.array([0.0, centre_y, BOTTOM_TOP + half_thickness + self.release_gap])
        # the footprint spans the hammer's z from -L/2 (handle end) to L/2 + 2h (head top)
        _, hammer_rot = self.hammer_pose()
        along = rot_z(turn) @ hammer_rot[:, 2]
        along[2] = 0.0
        return centre - hammer.head_halfsize * along

    def place_hammer(self) -> Generator[Move, None, bool]:
        """Carry the grasped hammer into the drawer and let it go; False if it was lost on the way up."""
        body = self.task.hammer.root_body
        # near the robot's base the arm cannot lift a downward hand (its elbow folds to its limit):
        # off the table, then out to ``clear_radius`` from the base, then up
        pos, rot = self.target
        yield Move(pos + [0.0, 0.0, 0.04], rot, CLOSE, settle=1)
        radial, distance = self._radial(pos)
        if distance < self.clear_radius:
            pos, rot = self.target
            out = pos.copy()
            out[:2] += (self.clear_radius - distance) * radial
            yield Move(out, rot, CLOSE, settle=1)
            yield from self.wait_still(max_steps=15, tol=0.003)
        yield from self.lift_to(self.carry_z)
        yield from self.wait_still(max_steps=15, tol=0.003)
        if not self.holding():  # it slipped out on the way up: pick it again
            yield from self.let_go(rise=0.0)
            return False
        # the finger axis along the cabinet's x (the hand, 20 cm long along it, then clears the roof): of
        # the two such turns, the one leaving the wrist joint nearest its centre (turning the hand by t
        # about z moves the joint by about -t)
        _, hammer_rot = self.hammer_pose()
        fingers = self.env.eef_pose()[1][:, 0]
        turn = wrap(self.cabinet_yaw() - float(np.arctan2(fingers[1], fingers[0])))
        turn = min((turn, wrap(turn + np.pi)), key=lambda t: abs(self.wrist() - t))
        goal_yaw = yaw_of(hammer_rot) + turn
        goal = self.drop_point(turn)
        above = goal + [0.0, 0.0, self.hover]
        # order 1 with the chosen goal yaw: carry turns by exactly ``turn``
        yield from self.carry(body, above, goal_yaw, 1)
        yield from self.wait_still()
        yield from self.carry(body, self.drop_point(0.0), goal_yaw, 1, settle=3, speed=0.6)
        yield from self.wait_still()
        yield from self.let_go(rise=0.1)
        return True

    def wait_still(self, max_steps: int = 20, tol: float = 0.0015, still_steps: int = 2) -> Iterator[Move]:
        """As the base class, with a looser stillness (1.5 mm per step) and a shorter cap: near the robot's
        base the arm sways for many steps, and four grasps and a carry have to fit into 500 steps."""
        yield from super().wait_still(max_steps=max_steps, tol=tol, still_steps=still_steps)

    def hammer_inside(self) -> bool:
        """The hammer's origin within the drawer's inside (drawer frame), below its walls' tops."""
        pos, _ = self.hammer_pose()
        local = self.in_drawer_frame(pos)
        return bool(
            abs(local[0]) < INTERIOR_HALF_WIDTH and INTERIOR_FRONT < local[1] < INTERIOR_BACK and local[2] < WALL_TOP
        )

    # -------------------------------------------------------------- plan
    def plan(self) -> Iterator[Move]:
        yield from self.open_drawer()
        for _ in range(self.hammer_tries):
            yield from self.pick_hammer()
            if self.holding() and (yield from self.place_hammer()) and self.hammer_inside():
                break
            if self.env.timestep > self.env.horizon - self.steps_to_finish:
                break  # no time for another try: close the drawer (on a hammer that may be inside)
        yield from self.close_drawer()
