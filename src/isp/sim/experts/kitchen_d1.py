"""Scripted expert of Kitchen D1: stove on, pot onto the stove, bread into the pot, pot to the serving
region, stove off.

Frames: the switch (turned by pi about z, as MimicGen places it) tilts about the world x axis: off
its pad leans towards world -y, and it is switched on by pushing the pad towards +y (past the hinge's
0), off by pushing it back towards -y. The pot's handles lie across its y axis at its +-y sides. The
hand always points down (leaning a little near the robot's base, as in HammerCleanup). The plan:

1. with closed fingers lying along the world x axis, come down on the -y side of the pad (the
   fingertips ``push_tip_above`` above the hinge) and push along +y to ``push_past`` beyond the switch's
   centre: the switch turns to its upper limit (on);
2. grasp the pot's handle nearer the robot's base (fingers across it, along the pot's y axis), lift
   it ``pot_lift`` and carry it, without turning it, until its centre is over the stove's, lower it
   onto the burner plate and let go;
3. grasp the bread across its short side, carry it over the pot's centre, lower it until its bottom is
   just below the pot's rim and let it drop in (the stove is on, the bread in the pot and the pot on
   the burner: cooked);
4. grasp a handle of the pot and carry it to ``serve_offset`` from the serving region's centre, turning
   it until that handle faces the robot (at the far end of the table a hand on the pot's far side
   would stretch the arm to its elbow's limit, from where it cannot come back), put it down, let go;
5. from the +y side push the pad back along -y (off).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from isp.sim.experts.base import CLOSE, OPEN, Move, closest_symmetric_yaw, gripper_yaw, wrap, yaw_of
from isp.sim.experts.hammer_cleanup_d1 import HammerCleanupExpert
from isp.sim.tasks.kitchen_d1 import (
    BREAD_HALF,
    BURNER_HALF,
    BURNER_Z,
    HINGE_Z,
    POT_BOTTOM,
    POT_HANDLE_HALF,
    POT_HANDLE_Y,
    POT_HANDLE_Z,
    POT_WALL_TOP,
)


class KitchenExpert(HammerCleanupExpert):
    """Switch on, pot to the stove, bread into the pot, pot served, switch off (see the module docstring)."""

    # switch
    push_tip_above = 0.035  # m above the hinge: where the fingertips push the pad
    tip_below_site = 0.01  # m from the grip site down to the closed fingertips
    push_start = 0.07  # m from the switch's centre (along y) where the hand comes down
    push_past = 0.012  # m beyond the switch's centre the hand pushes to
    push_clear_z = 0.06  # m above the push height for the moves to and from the switch
    push_speed = 0.5
    transit_z = 1.07  # grip-site height between the objects: the fingertips clear the pad (top 1.008)
    switch_tries = 2
    # pot
    pot_approach = 0.05
    pot_grip_down = 0.004  # m below the handle's centre
    pot_lift = 0.05  # m the pot is lifted to carry it
    pot_gap = 0.003  # m between the pot's bottom and what it is put on
    pot_tries = 2
    serve_offset = (-0.02, 0.05)  # pot centre from the serving region's (within MimicGen's 0.05, 0.10)
    # bread
    bread_approach = 0.06
    bread_grip_up = 0.003  # m above the bread's centre
    bread_below_rim = 0.004  # m of the bread's bottom below the pot's rim when it is let go
    bread_tries = 3

    # -------------------------------------------------------------- scene
    def pot_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.body_pose(self.task.pot.root_body)

    def bread_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.body_pose(self.task.bread.root_body)

    def fixture(self, name: str) -> np.ndarray:
        return self.task.fixture_pose(name)

    def grasp_yaw(self, object_yaw: float, order: int, pos: np.ndarray | None = None) -> float:
        """Of the symmetric yaws, the one that leaves the last joint nearest its centre at ``pos``: as
        HammerCleanup's, but with the turn of the arm about its base on the way there (a downward hand's
        yaw is about the first joint's angle minus the last one's), which swings the last joint by up to
        a radian between this task's places and drove it into its limit."""
        hand_pos, hand_rot = self.env.eef_pose()
        centre = gripper_yaw(hand_rot) + self.wrist()
        if pos is not None:
            base = self.body_pose(self.task.robots[0].robot_model.root_body)[0]
            azimuth = [float(np.arctan2(p[1] - base[1], p[0] - base[0])) for p in (hand_pos, pos)]
            centre += wrap(azimuth[1] - azimuth[0])
        return closest_symmetric_yaw(object_yaw, order, centre)

    # -------------------------------------------------------------- switch
    def push_switch(self, direction: float) -> Iterator[Move]:
        """Closed fingers down on the ``-direction`` side of the pad, push along ``direction`` y."""
        bx, by, bz, _ = self.fixture("button")
        z = bz + HINGE_Z + self.push_tip_above + self.tip_below_site
        start = np.array([bx, by - direction * self.push_start, z])
        yaw = self.grasp_yaw(-np.pi / 2, 2, start)  # fingers (site x) along the world x axis
        rot = self.approach_rotation(start, yaw)
        yield Move(self.target[0], self.target[1], CLOSE, settle=4)
        if self.target[0][2] < z + self.push_clear_z:
            yield from self.lift_to(z + self.push_clear_z)
        yield Move(start + [0.0, 0.0, self.push_clear_z], rot, CLOSE)
        yield from self.servo(start + [0.0, 0.0, self.push_clear_z], rot, CLOSE, iterations=1)
        offset = self.target[0] - (start + [0.0, 0.0, self.push_clear_z])
        offset[2] = 0.0
        yield Move(start + offset, rot, CLOSE, settle=2, speed=0.6)
        yield from self.wait_still()
        end = np.array([bx, by + direction * self.push_past, z]) + offset
        yield Move(end, rot, CLOSE, settle=4, speed=self.push_speed)
        yield from self.wait_still()
        yield Move(self.target[0] - [0.0, direction * 0.03, 0.0], rot, CLOSE)
        yield Move(self.target[0] + [0.0, 0.0, self.push_clear_z], rot, CLOSE)

    def switch(self, on: bool) -> Iterator[Move]:
        for _ in range(self.switch_tries):
            yield from self.push_switch(1.0 if on else -1.0)
            if self.task.stove_on() == on:
                return

    def transit_over(self, point: np.ndarray) -> Iterator[Move]:
        """Up to ``transit_z`` (the hand then clears the switch's pad, whichever way it leans) and over
        ``point`` at that height."""
        pos, rot = self.target
        if pos[2] < self.transit_z:
            yield from self.lift_to(self.transit_z)
        yield Move(np.array([point[0], point[1], max(pos[2], self.transit_z)]), rot, self._gripper)

    # -------------------------------------------------------------- pot
    def handle_point(self, sign: float) -> np.ndarray:
        pos, rot = self.pot_pose()
        return pos + rot @ np.array([0.0, sign * POT_HANDLE_Y, POT_HANDLE_Z - self.pot_grip_down])

    def pick_pot(self, sign: float, yaw: float | None = None) -> Iterator[Move]:
        """Grasp the handle at the pot's ``sign`` y side, fingers across it (along the pot's y axis), with
        the hand yaw of the two nearest ``yaw`` (None: chosen by :meth:`grasp_yaw`)."""
        chosen: list[float] = [] if yaw is None else [yaw]

        def locate() -> tuple[np.ndarray, float]:
            yaw = yaw_of(self.pot_pose()[1])  # site x = Rz(yaw) e_y along the pot's y
            point = self.handle_point(sign)
            chosen.append(closest_symmetric_yaw(yaw, 2, chosen[0]) if chosen else self.grasp_yaw(yaw, 2, point))
            return point, chosen[-1]

        yield from self.transit_over(self.handle_point(sign))
        yield from self.grasp(locate, approach=self.pot_approach)

    def nearer_handle(self) -> float:
        """The sign of the handle nearer the robot's base."""
        return min((1.0, -1.0), key=lambda s: self._radial(self.handle_point(s))[1])

    def move_pot(self, goal_xy: np.ndarray, floor_z: float, goal_yaw: float | None = None) -> Iterator[Move]:
        """Lift the grasped pot, carry it until its centre is over ``goal_xy`` (turned to ``goal_yaw``,
        None: unturned), put it down on a surface at height ``floor_z`` and let go."""
        body = self.task.pot.root_body
        pos, rot = self.target
        start_z = self.pot_pose()[0][2]
        yield Move(pos + [0.0, 0.0, 0.02], rot, CLOSE, settle=1)
        carry_z = max(start_z, floor_z - POT_BOTTOM) + self.pot_lift
        yield from self.carry(body, np.array([*self.pot_pose()[0][:2], carry_z]))
        yield from self.wait_still(max_steps=15, tol=0.003)
        if not self.holding():
            return
        above = np.array([goal_xy[0], goal_xy[1], carry_z])
        order = 0 if goal_yaw is None else 1
        yield from self.carry(body, above, goal_yaw, order)
        yield from self.wait_still()
        yield from self.carry(body, above, goal_yaw, order, speed=0.5)
        yield from self.wait_still()
        goal = np.array([goal_xy[0], goal_xy[1], floor_z - POT_BOTTOM + self.pot_gap])
        yield from self.carry(body, goal, goal_yaw, order, settle=3, speed=0.5)
        yield from self.wait_still()
        yield from self.let_go(rise=0.0)
        yield from self.wait_still()
        pos, rot = self.target
        yield Move(pos + [0.0, 0.0, 0.06], rot, OPEN, settle=1)

    def stove_goal(self) -> tuple[np.ndarray, float]:
        x, y, z, _ = self.fixture("stove")
        return np.array([x, y]), z + BURNER_Z + BURNER_HALF[2]

    def pot_on_stove(self) -> Iterator[Move]:
        for _ in range(self.pot_tries):
            yield from self.pick_pot(self.nearer_handle())
            if self.holding():
                yield from self.move_pot(*self.stove_goal())
            else:
                yield from self.let_go()
            if self.task.pot_on_stove():
                return

    def serve_grasp(self, goal_xy: np.ndarray) -> tuple[float, float, float]:
        """(handle sign, hand yaw, pot goal yaw) for serving. The pot is turned until the grasped handle
        faces the robot (world -x): at the far end of the table a hand on the pot's far side stretches
        the arm to its elbow's limit. Of the two handles and two hand yaws, the pair that keeps the last
        joint nearest its centre after the grasp and after the turn (a downward hand's yaw is about the
        first joint minus the last: turning the hand by t moves the last joint by -t, turning the arm
        about its base by a moves it by +a)."""
        pot_pos, pot_rot = self.pot_pose()
        pot_yaw = yaw_of(pot_rot)
        hand_pos, hand_rot = self.env.eef_pose()
        base = self.body_pose(self.task.robots[0].robot_model.root_body)[0]

        def azimuth(p: np.ndarray) -> float:
            return float(np.arctan2(p[1] - base[1], p[0] - base[0]))

        centre = gripper_yaw(hand_rot) + self.wrist() + wrap(azimuth(pot_pos) - azimuth(hand_pos))
        swing = wrap(azimuth(np.array([*goal_xy, 0.0])) - azimuth(pot_pos))
        options = []
        for sign in (1.0, -1.0):
            turn = wrap(sign * np.pi / 2 - pot_yaw)
            for yaw in (pot_yaw, pot_yaw + np.pi):
                after = wrap(centre - yaw)
                options.append((max(abs(after), abs(after - turn + swing)), sign, wrap(yaw), sign * np.pi / 2))
        _, sign, yaw, goal_yaw = min(options)
        return sign, yaw, goal_yaw

    def serve(self) -> Iterator[Move]:
        x, y, _, _ = self.fixture("serving_region")
        goal = np.array([x + self.serve_offset[0], y + self.serve_offset[1]])
        floor = self.task.table_offset[2]
        for _ in range(self.pot_tries):
            sign, yaw, goal_yaw = self.serve_grasp(goal)
            yield from self.pick_pot(sign, yaw)
            if self.holding():
                yield from self.move_pot(goal, floor, goal_yaw)
            else:
                yield from self.let_go()
            if self.task.pot_in_serving_region():
                return

    # -------------------------------------------------------------- bread
    def pick_bread(self) -> Iterator[Move]:
        """Grasp the bread across its short side (its x axis)."""
        chosen: list[float] = []

        def locate() -> tuple[np.ndarray, float]:
            pos, rot = self.bread_pose()
            yaw = yaw_of(rot) - np.pi / 2  # site x = Rz(yaw) e_y along the bread's x
            point = pos + [0.0, 0.0, self.bread_grip_up]
            chosen.append(closest_symmetric_yaw(yaw, 2, chosen[0]) if chosen else self.grasp_yaw(yaw, 2, point))
            return point, chosen[-1]

        yield from self.transit_over(self.bread_pose()[0])
        yield from self.grasp(locate, approach=self.bread_approach)

    def bread_into_pot(self) -> Iterator[Move]:
        body = self.task.bread.root_body
        pot, _ = self.pot_pose()
        rim = pot[2] + POT_WALL_TOP
        pos, rot = self.target
        carry_z = rim + POT_HANDLE_HALF[2] * 2 + BREAD_HALF[2] + 0.02
        yield Move(pos + [0.0, 0.0, 0.03], rot, CLOSE, settle=1)
        yield from self.carry(body, np.array([*self.bread_pose()[0][:2], carry_z]))
        yield from self.wait_still(max_steps=15, tol=0.003)
        if not self.holding():
            return
        above = np.array([pot[0], pot[1], carry_z])
        yield from self.carry(body, above)
        yield from self.wait_still()
        yield from self.carry(body, above, speed=0.5)
        yield from self.wait_still()
        goal = np.array([pot[0], pot[1], rim - self.bread_below_rim + BREAD_HALF[2]])
        yield from self.carry(body, goal, settle=2, speed=0.5)
        yield from self.wait_still()
        yield from self.let_go(rise=0.0)
        yield from self.wait_still()
        pos, rot = self.target
        yield Move(pos + [0.0, 0.0, 0.06], rot, OPEN, settle=1)

    def bread_in(self) -> bool:
        return self.task.bread_in_pot()

    # -------------------------------------------------------------- plan
    def plan(self) -> Iterator[Move]:
        yield from self.switch(on=True)
        yield from self.pot_on_stove()
        for _ in range(self.bread_tries):
            yield from self.pick_bread()
            if self.holding():
                yield from self.bread_into_pot()
            else:
                yield from self.let_go()
            if self.bread_in():
                break
        yield from self.serve()
        yield from self.switch(on=False)
