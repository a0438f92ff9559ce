"""Scripted expert of Coffee D2: put the pod into the holder, then close the lid.

Frames: the machine's frame (see :mod:`isp.sim.tasks.coffee_d2`): the holder lies towards the machine's
+y, the lid's hinge runs along its x axis. The hand always points down. The plan:

1. rise clear of the machine (the hand starts just above it), go over the pod, grasp it by its rim
   with the fingers across the direction to the robot's base;
2. lift it over the machine, carry it over the holder while turning the hand until the fingers lie
   along the machine's x axis (the hand's thin side then faces the open lid, which leans back over
   the machine's body), lower it until its bottom is ``entry_depth`` inside the holder (the fingers
   stay clear of the holder's wall) and let it drop in;
3. with closed fingers, come down behind the open lid (over the machine's body) and sweep along the
   machine's +y: the lid turns past vertical and falls shut;
4. press down on the lid's far half from above (in case it stopped part-way).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from isp.sim.experts.base import CLOSE, Move, down, gripper_yaw, wrap, yaw_of
from isp.sim.experts.primitives import PrimitiveExpert
from isp.sim.tasks.coffee_d2 import HOLDER_HALF_HEIGHT, LID_HALF, LID_POS, POD_HALF_HEIGHT


class CoffeeExpert(PrimitiveExpert):
    """Pod into the holder, lid swept shut, then pressed (see the module docstring)."""

    approach = 0.06
    grip_below_top = 0.015  # m from the pod's top down to the grip site (the fingertips 1 cm lower)
    carry_z = 1.09  # grip-site height while carrying the pod (the machine's top is at about 1.02)
    hover = 0.04  # m above the release pose before the last descent
    pod_carry_z = carry_z  # grip-site height of :meth:`insert_pod` (CoffeePreparation's is higher)
    pod_hover = hover  # and its hover over the release pose
    entry_depth = 0.012  # m of the pod's bottom inside the holder when it is released
    above_lid = 0.26  # machine-frame height of the hand while moving round the open lid
    sweep_z = 0.16  # machine-frame grip-site height of the sweep (the lid's hinge is at 0.106)
    sweep_from, sweep_to = -0.035, 0.10  # machine-frame y of the sweep (the hinge is at 0.0605)
    press_y = LID_POS[1] + 0.02  # machine-frame y where the lid is pressed
    press_z = LID_POS[2] + LID_HALF[2] + 0.006  # grip-site height: the fingertips 4 mm into the closed lid
    pod_tries = 2

    # -------------------------------------------------------------- scene
    @property
    def task(self):
        return self.env.robosuite_env

    def machine(self) -> tuple[np.ndarray, np.ndarray]:
        """(origin (3,), rotation (3, 3)) of the machine in the world."""
        return self.body_pose(self.task.coffee_machine.root_body)

    def machine_point(self, local: tuple[float, float, float]) -> np.ndarray:
        pos, rot = self.machine()
        return pos + rot @ np.asarray(local, dtype=np.float64)

    def holder(self) -> np.ndarray:
        return np.array(self.sim.data.body_xpos[self.task.holder_body_id])

    def pod(self) -> np.ndarray:
        return np.array(self.sim.data.body_xpos[self.task.pod_body_id])

    def hand_yaw(self) -> float:
        """Fingers (site x = Rz(yaw) e_y) along the machine's x axis (of the two, the nearer)."""
        return self.grasp_yaw(yaw_of(self.machine()[1]) - np.pi / 2, 2)

    # -------------------------------------------------------------- pod
    def approach_rotation(self, pos: np.ndarray, yaw: float) -> np.ndarray:
        """Straight down: a hand leaned at the grasp would hold the pod tilted over the holder."""
        return down(yaw)

    def pick_pod(self) -> Iterator[Move]:
        """Up to ``carry_z`` first (the hand starts just over the machine), then the grasp by the rim with
        the fingers across the direction to the robot's base (along which the arm sways near it)."""
        radial, _ = self._radial(self.pod())
        yaw = self.grasp_yaw(float(np.arctan2(radial[1], radial[0])), 2)

        def locate() -> tuple[np.ndarray, float]:
            return self.pod() + [0.0, 0.0, POD_HALF_HEIGHT - self.grip_below_top], yaw

        yield from self.lift_to(self.carry_z)
        yield from self.grasp_still(locate, self.approach, self.carry_z)

    def insert_pod(self) -> Iterator[Move]:
        """Carry the pod over the holder at ``pod_carry_z``, turning the hand to :meth:`hand_yaw` (the
        fingers along the machine's x axis), lower it to ``pod_hover`` above the release pose, then to
        the pose, and let it go (shared by Coffee D2 and CoffeePreparation D1)."""
        goal = self.holder()
        goal[2] += HOLDER_HALF_HEIGHT - self.entry_depth + POD_HALF_HEIGHT
        body = self.task.coffee_pod.root_body
        hand = gripper_yaw(self.target[1])
        goal_yaw = yaw_of(self.body_pose(body)[1]) + wrap(self.hand_yaw() - hand)
        yield from self.place(body, goal, goal_yaw, 1, hover=self.pod_hover, carry_z=self.pod_carry_z)
        yield from self.wait_still()

    def pod_inside(self) -> bool:
        """The pod's centre below the holder's top and near its axis."""
        pod, holder = self.pod(), self.holder()
        return bool(pod[2] < holder[2] + HOLDER_HALF_HEIGHT and np.linalg.norm(pod[:2] - holder[:2]) < 0.01)

    # -------------------------------------------------------------- lid
    def close_lid(self) -> Iterator[Move]:
        _, rot = self.target
        yield Move(self.target[0] + [0.0, 0.0, 0.04], rot, CLOSE, settle=4)
        yield Move(self.machine_point((0.0, self.press_y, self.above_lid)), rot, CLOSE)
        yield Move(self.machine_point((0.0, self.sweep_from, self.above_lid)), rot, CLOSE)
        yield Move(self.machine_point((0.0, self.sweep_from, self.sweep_z)), rot, CLOSE, settle=2)
        yield from self.wait_still()
        yield Move(self.machine_point((0.0, self.sweep_to, self.sweep_z)), rot, CLOSE, settle=4, speed=0.6)
        yield Move(self.machine_point((0.0, self.press_y, self.above_lid - 0.06)), rot, CLOSE)
        yield Move(self.machine_point((0.0, self.press_y, self.press_z)), rot, CLOSE, settle=6, speed=0.5)
        yield from self.wait_still()

    def brew(self) -> Iterator[Move]:
        """Pick the pod and insert it (up to ``pod_tries`` tries), then close the lid."""
        for _ in range(self.pod_tries):
            yield from self.pick_pod()
            if not self.holding():
                continue
            yield from self.insert_pod()
            if self.pod_inside():
                break
        yield from self.close_lid()

    # -------------------------------------------------------------- plan
    def plan(self) -> Iterator[Move]:
        yield from self.brew()
