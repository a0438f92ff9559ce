"""Scripted expert of CoffeePreparation D1: mug onto the machine's base, lid open, drawer open, pod
into the holder, lid closed.

Frames as in Coffee D2 (:mod:`isp.sim.experts.coffee_d2`: the holder towards the machine's +y, the
lid's hinge along its x axis) and HammerCleanup (:mod:`isp.sim.experts.hammer_cleanup_d1`: the drawer
pulled out along the cabinet's -y, which faces the table's centre here). The hand always points down
(leaning a little near the robot's base, as in HammerCleanup). The plan:

1. grasp the mug as in MugCleanup (near its rim, fingers along its y axis: the handle stays clear),
   carry it with the fingers along the machine's x axis (the hand is thin along the machine's y) to
   ``mug_y`` in front of the pod holder, over the base plate, lower it until it is ``release_gap``
   above the plate and let go (the hand stays in front of the holder and the lid);
2. rise above the lid first (a straight line from the mug would catch the lid's front edge), pinch
   the closed lid's sides near its front edge (fingers along the machine's x axis) and move
   the hand along the arc about the hinge to ``lid_open_to``: the lid turns in the pinch (about the
   finger axis, parallel to the hinge); let go past vertical, and it falls back against its limit;
3. open the drawer by its handle as in HammerCleanup (to ``open_to``: the pod's side of the drawer
   comes out from under the cabinet's roof);
4. grasp the pod by its rim with the fingers along the cabinet's x axis (the hand then clears the
   drawer's front panel and the roof; far from the robot's base the servoed grasp is precise enough),
   lift it above the open lid and put it into the holder as in Coffee D2;
5. sweep the lid shut and press it as in Coffee D2.
"""

from __future__ import annotations

from collections.abc import Generator, Iterator

import numpy as np

from isp.sim.experts.base import CLOSE, OPEN, Move, down, wrap, yaw_of
from isp.sim.experts.coffee_d2 import CoffeeExpert
from isp.sim.experts.mug_cleanup_d1 import MugCleanupExpert
from isp.sim.tasks.coffee_d2 import BASE_HALF, BASE_POS, LID_HALF, LID_POS, POD_HALF_HEIGHT
from isp.sim.tasks.mug_cleanup_d1 import MUG_HALF_HEIGHT

PLATE_TOP = BASE_POS[2] + BASE_HALF[2]  # machine frame
HINGE_Y, HINGE_Z = LID_POS[1] - LID_HALF[1], LID_POS[2]  # machine frame


class CoffeePreparationExpert(MugCleanupExpert, CoffeeExpert):
    """Mug, lid, drawer, pod, lid (see the module docstring). Drawer and mug primitives come from
    MugCleanup's expert (and HammerCleanup's), the pod insertion and the lid's closing from Coffee D2's."""

    # mug
    mug_y = 0.19  # machine-frame y of the mug's axis on the base plate (the holder ends at 0.1356)
    mug_hover = 0.03  # m above the goal before the last, slow descent
    mug_carry_z = 1.04
    # lid
    lid_grip_back = 0.012  # m behind the lid's front face: where its sides are pinched
    lid_grip_up = 0.001  # m above the lid's mid-plane
    lid_approach = 0.05
    lid_open_to = np.radians(112.0)  # hinge angle the pinched lid is turned to
    lid_open_enough = np.radians(100.0)
    lid_arc_steps = 8
    lid_arc_speed = 0.8
    lid_tries = 2
    # drawer (MimicGen's long drawer stops about 0.198 m out)
    open_to = -0.185
    open_enough = -0.165
    # pod
    pod_grip_below_top = 0.012  # m: the open fingertips clear the drawer's side rails
    pod_approach = 0.05
    pod_transit_z = 1.0
    pod_carry_z = 1.14  # grip-site height carrying the pod: its bottom clears the open lid (top about 1.10)
    pod_hover = 0.04  # (the insertion itself is Coffee D2's :meth:`CoffeeExpert.insert_pod`)
    pod_tries = 2

    # -------------------------------------------------------------- scene
    def mug_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.body_pose(self.task.mug.root_body)

    def machine_yaw(self) -> float:
        return yaw_of(self.machine()[1])

    def fingers_along_machine_x(self) -> float:
        """Hand yaw with the fingers (site x = Rz(yaw) e_y) along the machine's x axis, nearest the wrist's centre."""
        return self.grasp_yaw(self.machine_yaw() - np.pi / 2, 2)

    # -------------------------------------------------------------- mug
    def mug_goal(self, hover: float = 0.0) -> np.ndarray:
        """World goal of the mug's origin over the base plate (``hover`` higher)."""
        return self.machine_point((0.0, self.mug_y, PLATE_TOP + MUG_HALF_HEIGHT + self.release_gap + hover))

    def place_mug(self) -> Generator[Move, None, bool]:
        """Carry the grasped mug in front of the holder, onto the plate; False if it was lost on the way up."""
        body = self.task.mug.root_body
        pos, rot = self.target
        yield Move(pos + [0.0, 0.0, 0.04], rot, CLOSE, settle=1)
        yield from self.lift_to(self.mug_carry_z)
        yield from self.wait_still(max_steps=15, tol=0.003)
        if not self.holding():
            yield from self.let_go(rise=0.0)
            return False
        fingers = self.env.eef_pose()[1][:, 0]
        turn = wrap(self.machine_yaw() - float(np.arctan2(fingers[1], fingers[0])))
        turn = min((turn, wrap(turn + np.pi)), key=lambda t: abs(self.wrist() - t))
        goal_yaw = yaw_of(self.mug_pose()[1]) + turn
        # over the goal at the carrying height (the hand's underside above the machine's top), then down
        above = self.mug_goal()
        above[2] = self.mug_pose()[0][2]
        yield from self.carry(body, above, goal_yaw, 1)
        yield from self.wait_still()
        yield from self.carry(body, self.mug_goal(hover=self.mug_hover), goal_yaw, 1, speed=0.6)
        yield from self.wait_still()
        yield from self.carry(body, self.mug_goal(), goal_yaw, 1, settle=3, speed=0.6)
        yield from self.wait_still()
        yield from self.let_go(rise=0.1)
        return True

    def mug_placed(self) -> bool:
        return self.task.mug_on_machine()

    # -------------------------------------------------------------- lid
    def lid_grip(self, angle: float) -> np.ndarray:
        """World grip point on the lid turned to hinge ``angle``: ``lid_grip_back`` behind its front face."""
        radius = LID_POS[1] + LID_HALF[1] - self.lid_grip_back - HINGE_Y
        y = HINGE_Y + radius * np.cos(angle) - self.lid_grip_up * np.sin(angle)
        z = HINGE_Z + radius * np.sin(angle) + self.lid_grip_up * np.cos(angle)
        return self.machine_point((0.0, y, z))

    def open_lid(self) -> Iterator[Move]:
        for _ in range(self.lid_tries):
            rot = down(self.fingers_along_machine_x())
            point = self.lid_grip(max(self.task.hinge_angle, 0.0))
            yield from self.descend_onto_lid(point, rot)
            yield Move(self.target[0], rot, CLOSE, settle=self.close_steps)
            yield from self.wait_fingers()
            if self.holding():
                start = max(self.task.hinge_angle, 0.0)
                offset = self.target[0] - self.lid_grip(start)
                for angle in np.linspace(start, self.lid_open_to, self.lid_arc_steps + 1)[1:]:
                    yield Move(self.lid_grip(angle) + offset, rot, CLOSE, speed=self.lid_arc_speed)
                yield from self.wait_still()
            yield from self.let_go(rise=0.06)
            yield from self.wait_still()
            if self.task.hinge_angle > self.lid_open_enough:
                return

    def descend_onto_lid(self, point: np.ndarray, rot: np.ndarray) -> Iterator[Move]:
        """Up first, then over the grip point (coming from the mug, in front of the lid and below its
        top, a straight line would catch the lid's front edge), servo, down beside the lid's sides."""
        above = point + [0.0, 0.0, self.lid_approach]
        if self.target[0][2] < above[2]:
            yield from self.lift_to(above[2])
        yield Move(above, rot, OPEN)
        yield from self.servo(above, rot, OPEN)
        offset = self.target[0] - above
        offset[2] = 0.0
        yield Move(point + offset, rot, OPEN, settle=2, speed=0.5)
        yield from self.wait_still()

    # -------------------------------------------------------------- pod
    def pick_pod(self) -> Iterator[Move]:
        """From the drawer: over it at ``pod_transit_z`` (above the cabinet's roof), fingers along the
        cabinet's x axis, grasping the rim."""
        yaw = self.grasp_yaw(self.cabinet_yaw() - np.pi / 2, 2)

        def locate() -> tuple[np.ndarray, float]:
            return self.pod() + [0.0, 0.0, POD_HALF_HEIGHT - self.pod_grip_below_top], yaw

        yield from self.lift_to(self.pod_transit_z)
        pos, _ = locate()
        yield Move(np.array([pos[0], pos[1], self.pod_transit_z]), self.target[1], OPEN)
        # far from the robot's base the arm hardly sways: the servoed grasp, not the slower grasp_still
        yield from self.grasp(locate, approach=self.pod_approach)

    # -------------------------------------------------------------- plan
    def plan(self) -> Iterator[Move]:
        for _ in range(self.mug_tries):
            yield from self.pick_mug()
            if self.holding() and not self.centred():
                yield from self.let_go(rise=self.mug_approach)
                continue
            if self.holding() and (yield from self.place_mug()) and self.mug_placed():
                break
        yield from self.open_lid()
        yield from self.open_drawer()
        yield from self.brew()
