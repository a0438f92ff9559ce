"""Scripted expert of MugCleanup D1: open the drawer, put the mug in upright, close the drawer.

The drawer is opened and closed as in HammerCleanup (:class:`HammerCleanupExpert`, same cabinet). The
mug is grasped from above across its body, the fingers along the mug's y axis (its handle sticks out
along x, so it stays clear of them), near its rim; the hand keeps its orientation, so the mug stays
upright. It is carried over the exposed part of the drawer with the fingers along the cabinet's x
axis (so the hand clears the cabinet's roof), lowered until it is ``release_gap`` above the drawer's
bottom, with the fingertips still about level with the drawer's walls, and let go.
"""

from __future__ import annotations

from collections.abc import Generator, Iterator

import numpy as np

from isp.sim.experts.base import CLOSE, Move, closest_symmetric_yaw, rot_z, wrap, yaw_of
from isp.sim.experts.cabinet import BOTTOM_TOP, INTERIOR_BACK, INTERIOR_FRONT, INTERIOR_HALF_WIDTH, ROOF_FRONT, WALL_TOP
from isp.sim.experts.hammer_cleanup_d1 import HammerCleanupExpert
from isp.sim.tasks.mug_cleanup_d1 import HANDLE_REACH, MUG_HALF_HEIGHT, MUG_RADIUS


class MugCleanupExpert(HammerCleanupExpert):
    """Open the drawer, put the mug in upright, push the drawer shut (see the module docstring)."""

    carry_z = 1.04  # hand height while carrying the mug over the drawer's front (its top at 0.934)
    grip_below_top = 0.02  # m from the mug's rim down to the grip site (nearer the rim the pads catch on it)
    mug_approach = 0.05  # m above the grasp point before descending onto it
    release_gap = 0.015  # m between the mug and the drawer's bottom when released
    mug_tries = 3
    centre_tol = 0.005  # m

    def mug_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.body_pose(self.task.cleanup_object.root_body)

    def pick_mug(self) -> Iterator[Move]:
        """Grasp near the rim, fingers along the mug's y axis; the yaw is chosen once."""
        chosen: list[float] = []

        def locate() -> tuple[np.ndarray, float]:
            pos, rot = self.mug_pose()
            yaw = yaw_of(rot)  # site x = Rz(yaw) e_y along the mug's y
            chosen.append(closest_symmetric_yaw(yaw, 2, chosen[0]) if chosen else self.grasp_yaw(yaw, 2, pos))
            return pos + [0.0, 0.0, MUG_HALF_HEIGHT - self.grip_below_top], chosen[-1]

        yield from self.grasp_still(locate, self.mug_approach, self.carry_z)

    def centred(self) -> bool:
        """The grasped mug's axis within ``centre_tol`` of the grip site across the finger axis: off
        centre, the cylinder rolls out over the pads' edges while it is carried."""
        pos, rot = self.env.eef_pose()
        offset = self.mug_pose()[0] - pos
        across = offset - (offset @ rot[:, 0]) * rot[:, 0]
        across -= (across @ rot[:, 2]) * rot[:, 2]
        return bool(np.linalg.norm(across) < self.centre_tol)

    def mug_drop_point(self, turn: float) -> np.ndarray:
        """World goal of the mug's origin after turning it by ``turn``: its footprint (the cup and the
        handle) centred over the drawer's exposed inside, ``release_gap`` above the bottom."""
        task = self.task
        exposed_back = min(INTERIOR_BACK, ROOF_FRONT - task.drawer_qpos)
        pos, rot = self.drawer_frame()
        local = [0.0, 0.5 * (INTERIOR_FRONT + exposed_back), BOTTOM_TOP + MUG_HALF_HEIGHT + self.release_gap]
        handle = rot_z(turn) @ self.mug_pose()[1][:, 0]
        handle[2] = 0.0
        return pos + rot @ np.array(local) - 0.5 * (HANDLE_REACH - MUG_RADIUS) * handle

    def place_mug(self) -> Generator[Move, None, bool]:
        """Carry the grasped mug into the drawer and let it go; False if it was lost on the way up."""
        body = self.task.cleanup_object.root_body
        pos, rot = self.target
        yield Move(pos + [0.0, 0.0, 0.04], rot, CLOSE, settle=1)
        radial, distance = self._radial(pos)
        if distance < self.clear_radius:  # near the base: out first, then up (as the hammer)
            out = self.target[0]
            out[:2] += (self.clear_radius - distance) * radial
            yield Move(out, rot, CLOSE, settle=1)
            yield from self.wait_still(max_steps=15, tol=0.003)
        yield from self.lift_to(self.carry_z)
        yield from self.wait_still(max_steps=15, tol=0.003)
        if not self.holding():
            yield from self.let_go(rise=0.0)
            return False
        fingers = self.env.eef_pose()[1][:, 0]
        turn = wrap(self.cabinet_yaw() - float(np.arctan2(fingers[1], fingers[0])))
        turn = min((turn, wrap(turn + np.pi)), key=lambda t: abs(self.wrist() - t))
        goal_yaw = yaw_of(self.mug_pose()[1]) + turn
        yield from self.carry(body, self.mug_drop_point(turn) + [0.0, 0.0, self.hover], goal_yaw, 1)
        yield from self.wait_still()
        yield from self.carry(body, self.mug_drop_point(0.0), goal_yaw, 1, settle=3, speed=0.6)
        yield from self.wait_still()
        yield from self.let_go(rise=0.1)
        return True

    def mug_inside(self) -> bool:
        """The mug's origin within the drawer's inside (drawer frame), its bottom below the walls' tops."""
        pos, _ = self.mug_pose()
        local = self.in_drawer_frame(pos)
        inside = abs(local[0]) < INTERIOR_HALF_WIDTH and INTERIOR_FRONT < local[1] < INTERIOR_BACK
        return bool(inside and local[2] - MUG_HALF_HEIGHT < WALL_TOP)

    def plan(self) -> Iterator[Move]:
        yield from self.open_drawer()
        for _ in range(self.mug_tries):
            yield from self.pick_mug()
            if self.holding() and not self.centred():
                yield from self.let_go(rise=self.mug_approach)
                continue
            if self.holding() and (yield from self.place_mug()) and self.mug_inside():
                break
            if self.env.timestep > self.env.horizon - self.steps_to_finish:
                break  # no time for another try: close the drawer
        yield from self.close_drawer()
