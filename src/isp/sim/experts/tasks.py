"""Scripted experts of the first-tier tasks, built from grasp / carry / release primitives.

Grasp yaw is chosen by the object's symmetry: of the yaws that grasp the object equivalently
(every 90 degrees for a cube or the square peg, every 180 for a nut handle or a box) the one nearest
the gripper's current yaw, so the wrist never turns more than 45 (or 90) degrees.
"""

from __future__ import annotations

from typing import Iterator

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


class PrimitiveExpert(WaypointExpert):
    """Grasp, carry (a rigid turn about z plus a translation of hand and object) and release."""

    approach = 0.08  # m above a grasp point before descending
    close_steps = 10
    open_steps = 8

    def grasp(self, pos: np.ndarray, yaw: float, approach: float | None = None) -> Iterator[Move]:
        """Open above ``pos``, descend, close."""
        rot = down(yaw)
        above = pos + [0.0, 0.0, self.approach if approach is None else approach]
        yield Move(above, rot, OPEN)
        yield Move(pos, rot, OPEN, settle=3, speed=0.6)
        yield Move(pos, rot, CLOSE, settle=self.close_steps)

    def lift_to(self, z: float, settle: int = 2, speed: float = 1.0) -> Iterator[Move]:
        pos, rot = self.target
        yield Move(np.array([pos[0], pos[1], z]), rot, self._gripper, settle=settle, speed=speed)

    def grasp_yaw(self, object_yaw: float, order: int) -> float:
        return closest_symmetric_yaw(object_yaw, order, gripper_yaw(self.target[1]))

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
        if goal_yaw is None or order == 0:
            turn = 0.0
        else:
            obj_yaw = yaw_of(obj_rot)
            turn = closest_symmetric_yaw(goal_yaw, order, obj_yaw) - obj_yaw
        rz = rot_z(turn)
        hand_goal = goal + rz @ (hand_pos - obj_pos)
        yield Move(hand_goal + (cmd_pos - hand_pos), rz @ cmd_rot, CLOSE, settle=settle, speed=speed)

    def release(self, retreat: float = 0.06) -> Iterator[Move]:
        pos, rot = self.target
        yield Move(pos, rot, OPEN, settle=self.open_steps)
        yield Move(pos + [0.0, 0.0, retreat], rot, OPEN, settle=2)

    def place(self, body: str, goal: np.ndarray, goal_yaw: float | None, order: int, hover: float, carry_z: float) -> Iterator[Move]:
        """Lift to ``carry_z``, go over ``goal`` at ``hover`` above it, refine, descend slowly, release."""
        yield from self.lift_to(carry_z)
        above = goal + [0.0, 0.0, hover]
        yield from self.carry(body, above, goal_yaw, order, settle=4)
        yield from self.carry(body, above, goal_yaw, order, settle=2, speed=0.5)  # correct the residual error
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
        pos, yaw, half = self.cube(name)
        yield from self.grasp(pos - [0.0, 0.0, 0.25 * half], self.grasp_yaw(yaw, 4))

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

    def pick_nut(self, nut) -> Iterator[Move]:
        handle = self.site_pos(f"{nut.name}_handle_site")
        _, rot = self.body_pose(nut.root_body)
        yield from self.grasp(handle + [0.0, 0.0, 0.0], self.grasp_yaw(yaw_of(rot), 2))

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
