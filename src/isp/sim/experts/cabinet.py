"""Drawer skills for the cabinet of HammerCleanup, MugCleanup and CoffeePreparation
(:mod:`isp.sim.tasks.cabinet`): grasp the handle bar and pull the drawer open, push it shut.

Frames: the cabinet's yaw ``psi``; the drawer slides along the cabinet's y axis ``a = Rz(psi) e_y``
(pulled out along ``-a``, slide joint ``q <= 0``). Opening grasps the handle bar (fingers closing
along ``a``, across the bar) and pulls along ``-a`` until the drawer is ``open_to`` out, re-grasping
while it has not followed far enough; closing puts the closed fingers against the outer side of the
bar and pushes along ``+a`` past the closed position (the joint limit stops the drawer).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from isp.sim.experts.base import CLOSE, OPEN, Move, closest_symmetric_yaw, yaw_of
from isp.sim.experts.primitives import PrimitiveExpert

# drawer geometry (drawer frame, metres; see isp.sim.tasks.cabinet)
BOTTOM_TOP = -0.04 + 0.008  # top face of the bottom plate
INTERIOR_BACK = 0.065 - 0.008  # inner face of the back wall
INTERIOR_FRONT = -0.095 + 0.010  # inner face of the front panel
ROOF_FRONT = -0.092 - (-0.01)  # the roof's front edge, drawer frame when closed (cabinet y -0.092)
INTERIOR_HALF_WIDTH = 0.072 - 0.008  # inner faces of the side walls
WALL_TOP = 0.028  # top of the side walls
HANDLE_RADIUS = 0.009
# Panda fingers, along the closing axis from the grip site (measured): open, the pads' inner faces are
# 0.039 m out and the fingers' outer faces 0.061 m; closed, the outer faces are about 0.022 m out
OPEN_PAD, OPEN_OUTER, CLOSED_OUTER = 0.039, 0.061, 0.022
BAR_TO_FRONT = 0.16 - 0.105  # m from the bar's axis to the drawer front's outer face


class DrawerExpert(PrimitiveExpert):
    """Open and close the cabinet's drawer by its handle (see the module docstring)."""

    open_to = -0.125  # m of slide: leaves about 12 cm of the drawer's inside exposed (the stop is at ~-0.145)
    open_enough = -0.105
    pull_tries = 3
    push_past = 0.02  # m beyond the closed position
    pull_speed = 0.8
    handle_approach = 0.05  # m above the bar before descending onto it
    handle_close_steps = 8
    push_offset = 0.045  # m outward of the bar: where the closed fingers come down before pushing
    # grip centre outward of the bar: the open inner finger passes between the bar and the drawer's front
    # (it fits for offsets in [OPEN_OUTER - BAR_TO_FRONT, OPEN_PAD - HANDLE_RADIUS] = [0.006, 0.030])
    handle_offset = 0.018

    # -------------------------------------------------------------- scene
    @property
    def task(self):
        return self.env.robosuite_env

    def drawer_axis(self) -> np.ndarray:
        """(3,) the cabinet's y axis in the world (the drawer is pulled out along its negative)."""
        rot = np.array(self.sim.data.body_xmat[self.task.cabinet_body_id]).reshape(3, 3)
        return rot[:, 1]

    def cabinet_yaw(self) -> float:
        return yaw_of(np.array(self.sim.data.body_xmat[self.task.cabinet_body_id]).reshape(3, 3))

    def handle(self) -> np.ndarray:
        return np.array(self.sim.data.site_xpos[self.task.handle_site_id])

    def drawer_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """(origin (3,), rotation (3, 3)) of the drawer's body in the world."""
        task = self.task
        return np.array(self.sim.data.body_xpos[task.drawer_body_id]), np.array(
            self.sim.data.body_xmat[task.drawer_body_id]
        ).reshape(3, 3)

    def in_drawer_frame(self, point: np.ndarray) -> np.ndarray:
        """(3,) a world point in the drawer's frame."""
        origin, rot = self.drawer_frame()
        return rot.T @ (point - origin)

    # -------------------------------------------------------------- drawer
    def grasp_handle(self) -> Iterator[Move]:
        """The bar is fixed: over it (servoed: the open inner finger passes within 12 mm of the bar and
        of the drawer's front), down, close; the full grasp (with retries) only if the fingers closed on
        nothing. The grip is centred ``handle_offset`` outward of the bar."""
        yaw = self.grasp_yaw(self.cabinet_yaw(), 2)

        def locate() -> tuple[np.ndarray, float]:
            # fingers (site x = Rz(yaw) e_y) along the drawer's axis, i.e. across the bar
            point = self.handle() - self.handle_offset * self.drawer_axis()
            return point, closest_symmetric_yaw(self.cabinet_yaw(), 2, yaw)

        point, yaw = locate()
        rot = self.approach_rotation(point, yaw)
        yield from self.descend_onto(point, rot, OPEN, servo_iterations=2, max_steps=12, tol=0.002)
        yield Move(self.target[0], rot, CLOSE, settle=self.handle_close_steps)
        yield from self.wait_fingers(max_steps=10)
        if not self.holding():
            yield Move(self.target[0] + [0.0, 0.0, self.handle_approach], rot, OPEN, settle=4)
            yield from self.grasp(locate, approach=self.handle_approach)

    def descend_onto(
        self, point: np.ndarray, rot: np.ndarray, gripper: float, servo_iterations: int, max_steps: int, tol: float
    ) -> Iterator[Move]:
        """``handle_approach`` above ``point``, servo over it, descend keeping the servo's horizontal
        correction, and wait until the hand is still (``max_steps``, ``tol`` as in ``wait_still``)."""
        above = point + [0.0, 0.0, self.handle_approach]
        yield Move(above, rot, gripper)
        yield from self.servo(above, rot, gripper, iterations=servo_iterations)
        offset = self.target[0] - above
        offset[2] = 0.0
        yield Move(point + offset, rot, gripper, settle=2, speed=0.7)
        yield from self.wait_still(max_steps=max_steps, tol=tol)

    def slide(self, goal_q: float) -> Iterator[Move]:
        """With the handle grasped, move the hand along the drawer's axis by ``goal_q - q``."""
        pos, rot = self.target
        shift = (goal_q - self.task.drawer_qpos) * self.drawer_axis()
        yield Move(pos + shift, rot, CLOSE, settle=2, speed=self.pull_speed)
        yield from self.wait_still()

    def let_go(self, rise: float = 0.08) -> Iterator[Move]:
        pos, rot = self.target
        yield Move(pos, rot, OPEN, settle=self.open_steps)
        yield Move(pos + [0.0, 0.0, rise], rot, OPEN, settle=1)

    def open_drawer(self) -> Iterator[Move]:
        for _ in range(self.pull_tries):
            yield from self.grasp_handle()
            yield from self.slide(self.open_to)
            yield from self.let_go()
            if self.task.drawer_qpos < self.open_enough:
                return

    def push_handle(self) -> Iterator[Move]:
        """Closed fingers against the outer side of the bar (they close on the way there), pushed along
        ``+a`` past the closed position: the joint limit stops the drawer."""
        yaw = self.grasp_yaw(self.cabinet_yaw(), 2)
        point = self.handle() - self.push_offset * self.drawer_axis()
        rot = self.approach_rotation(point, yaw)
        yield from self.descend_onto(point, rot, CLOSE, servo_iterations=1, max_steps=10, tol=0.003)
        pos, rot = self.target
        travel = self.push_offset - HANDLE_RADIUS - CLOSED_OUTER + (self.push_past - self.task.drawer_qpos)
        yield Move(pos + travel * self.drawer_axis(), rot, CLOSE, settle=2, speed=self.pull_speed)
        yield from self.wait_still()

    def close_drawer(self) -> Iterator[Move]:
        for _ in range(self.pull_tries):
            yield from self.push_handle()
            if self.task.drawer_closed():
                return
            pos, rot = self.target
            yield Move(pos + [0.0, 0.0, self.handle_approach], rot, CLOSE)
