"""Scripted expert of Threading D0: grasp the needle's handle, line its bar up with the ring's hole, push.

The fingers close across the handle (along the needle's x axis), so the bar sticks out of the hand
horizontally. The hand lifts the needle over the tripod's height, turns it about z until the bar
points along the hole's axis, lowers it in front of the ring and then aligns the BAR itself (its
measured tip and direction, not the commanded hand pose) with the hole's axis line: each correction
rotates hand and needle together by the rotation taking the bar's direction onto the axis and
shifts them so the tip lands on the line. The hole leaves 3 mm around the bar, so the alignment is
repeated until the tip is within 1 mm of the line before the bar is pushed through, slowly, until
its centre reaches the ring's centre.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from isp.sim.experts.base import CLOSE, Move, rotation_angle, yaw_of
from isp.sim.experts.primitives import PrimitiveExpert


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` onto unit vector ``b`` (not opposite)."""
    v, c = np.cross(a, b), float(a @ b)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + (k @ k) / (1.0 + c)


class ThreadingExpert(PrimitiveExpert):
    keep_wrist_neutral = True  # grasp yaw nearest 0: the quarter turn to the ring then ends near +90 deg

    carry_z = 1.06  # m, grip-site height while carrying (the ring's top is at about 0.99)
    standoff = 0.025  # m between the bar's tip and the ring's centre before pushing
    align_tol = 0.001  # m, tip off the hole's axis line before pushing
    align_tries = 6
    push_speed = 0.25  # of the step limits: about 4 mm per step

    # ------------------------------------------------------------------ scene
    @property
    def task(self):
        return self.env.robosuite_env

    def needle(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(tip (3,), bar centre (3,), unit direction tip -> handle (3,)) in the world."""
        task = self.task
        _, rot = self.body_pose(task.needle.root_body)
        centre = task.needle_center()
        direction = rot[:, 1]
        return centre - task.needle.BAR_HALF[1] * direction, centre, direction

    def hole(self) -> tuple[np.ndarray, np.ndarray]:
        """(ring centre (3,), unit axis pointing from the ring towards the side the needle comes from)."""
        task = self.task
        _, rot = self.body_pose(task.tripod.root_body)
        axis = rot[:, 0]
        needle_side = self.body_pose(task.needle.root_body)[0] - task.ring_center()
        if axis[:2] @ needle_side[:2] < 0:
            axis = -axis
        return task.ring_center(), axis

    # ------------------------------------------------------------------ motions
    def grasp_handle(self) -> Iterator[Move]:
        def locate() -> tuple[np.ndarray, float]:
            pos, rot = self.body_pose(self.task.needle.root_body)
            handle = pos + rot @ np.array(self.task.needle.HANDLE_POS)
            # fingers (site x) along the needle's x axis: site x = (-sin yaw, cos yaw)
            return handle, self.grasp_yaw(yaw_of(rot) - np.pi / 2, 2, handle)

        yield from self.grasp(locate)

    def move_bar(
        self, tip_goal: np.ndarray, direction_goal: np.ndarray, speed: float = 1.0, settle: int = 2
    ) -> Iterator[Move]:
        """Move hand and needle rigidly so the bar's tip goes to ``tip_goal`` and its direction (tip ->
        handle) to ``direction_goal``; the hand's current tracking error is added to the command."""
        tip, _, direction = self.needle()
        hand, _ = self.env.eef_pose()
        cmd_pos, cmd_rot = self.target
        turn = _rotation_between(direction, direction_goal / np.linalg.norm(direction_goal))
        lag = cmd_pos - hand
        lag *= min(1.0, self.max_correction / max(float(np.linalg.norm(lag)), 1e-9))
        yield Move(tip_goal + turn @ (hand - tip) + lag, turn @ cmd_rot, CLOSE, settle=settle, speed=speed)

    def off_axis(self) -> float:
        """Distance (m) of the bar's tip from the hole's axis line plus the lever of its direction error."""
        ring, axis = self.hole()
        tip, _, direction = self.needle()
        rel = tip - ring
        return float(
            np.linalg.norm(rel - (rel @ axis) * axis)
            + 0.12 * rotation_angle(np.eye(3), _rotation_between(direction, axis))
        )

    def plan(self) -> Iterator[Move]:
        yield from self.grasp_handle()
        if not self.holding():
            return
        yield from self.lift_to(self.carry_z)
        ring, axis = self.hole()
        above = ring + self.standoff * axis
        above[2] = self.carry_z - (self.env.eef_pose()[0][2] - self.needle()[0][2])
        yield from self.move_bar(above, axis)
        yield from self.wait_still()
        yield from self.move_bar(above, axis, speed=0.5)
        yield from self.wait_still()
        front = ring + self.standoff * axis
        yield from self.move_bar(front, axis, speed=0.5)
        for _ in range(self.align_tries):
            yield from self.wait_still()
            if self.off_axis() < self.align_tol:
                break
            yield from self.move_bar(front, axis, speed=0.5)
        # push: the bar's centre to the ring's centre (the tip then 6 cm past the ring)
        through = ring - self.task.needle.BAR_HALF[1] * axis
        yield from self.move_bar(through, axis, speed=self.push_speed, settle=10)
        yield from self.wait_still()
        yield from self.move_bar(through, axis, speed=self.push_speed, settle=20)
