"""Scripted expert of ThreePieceAssembly D0: piece 1 into the base's hole, then piece 2 over its ridge.

Piece 1 is grasped by its ridge (fingers across it), piece 2 by its handle cube. Each piece is
carried high, brought over its goal, lined up there by re-measuring the piece itself (the carry
corrects for the controller's tracking error and any slip in the grasp), lowered to just above
the entry, lined up again, and pushed home slowly before the gripper opens. The tolerances are
tight: 6 mm per side for the plate in the hole, 3 mm per side for the ridge in piece 2's slot.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from isp.sim.experts.base import Move, yaw_of
from isp.sim.experts.tasks import PrimitiveExpert

# heights (m) of grasp points above a piece's body origin (the centre of its bounding box)
RIDGE_GRASP = 0.031  # piece 1's ridge spans -0.017..+0.051; the palm is 0.031 above the grip site
HANDLE_GRASP = 0.062  # piece 2's handle spans +0.04..+0.08


class ThreePieceAssemblyExpert(PrimitiveExpert):
    keep_wrist_neutral = True
    hover = 0.03  # m above the entry height where a piece is lined up first
    clearance = 0.012  # m between a piece's bottom and what it is lowered onto, at the entry height
    align_tries = 3

    def piece(self, name: str) -> tuple[np.ndarray, float]:
        """(body origin (3,), yaw) of ``base``, ``piece_1`` or ``piece_2``."""
        pos, rot = self.body_pose(getattr(self.env.robosuite_env, name).root_body)
        return pos, yaw_of(rot)

    def pick_piece_1(self) -> Iterator[Move]:
        def locate() -> tuple[np.ndarray, float]:
            pos, yaw = self.piece("piece_1")
            # the ridge runs along the piece's local y: fingers (grip-site x) along its local x
            return pos + [0.0, 0.0, RIDGE_GRASP], self.grasp_yaw(yaw - np.pi / 2, 2)

        yield from self.grasp(locate)

    def pick_piece_2(self) -> Iterator[Move]:
        def locate() -> tuple[np.ndarray, float]:
            pos, yaw = self.piece("piece_2")
            return pos + [0.0, 0.0, HANDLE_GRASP], self.grasp_yaw(yaw, 4)

        yield from self.grasp(locate)

    def insert(self, name: str, goal: np.ndarray, entry: float, goal_yaw: float, order: int) -> Iterator[Move]:
        """Carry the grasped piece ``name`` so that its origin ends at ``goal`` (3,) with its yaw at
        ``goal_yaw`` mod 2 pi / order; ``entry`` is the origin height at which the piece's bottom is just
        above whatever it must go into or over."""
        root = getattr(self.env.robosuite_env, name).root_body
        pos, _ = self.piece(name)
        hand, _ = self.env.eef_pose()
        above = np.array([goal[0], goal[1], entry + self.hover])
        yield from self.lift_to(hand[2] + (above[2] - pos[2]))
        yield from self.carry(root, above, goal_yaw, order)
        for _ in range(self.align_tries):
            yield from self.wait_still()
            if self._aligned(name, above[:2], 0.002):
                break
            yield from self.carry(root, above, goal_yaw, order, speed=0.5)
        at_entry = np.array([goal[0], goal[1], entry])
        yield from self.carry(root, at_entry, goal_yaw, order, speed=0.4)
        for _ in range(self.align_tries):
            yield from self.wait_still()
            if self._aligned(name, goal[:2], 0.0015):
                break
            yield from self.carry(root, at_entry, goal_yaw, order, speed=0.3)
        yield from self.carry(root, goal, goal_yaw, order, settle=4, speed=0.3)
        yield from self.wait_still()
        yield from self.release(retreat=0.08)

    def _aligned(self, name: str, xy: np.ndarray, tol: float) -> bool:
        return bool(np.linalg.norm(self.piece(name)[0][:2] - xy) < tol)

    def plan(self) -> Iterator[Move]:
        base, base_yaw = self.piece("base")
        table = base[2] - 0.019  # the base is one 0.038 m voxel thick
        base_top = base[2] + 0.019

        # piece 1 (plate 0.034 m thick, origin 0.051 above its bottom) into the hole, onto the table
        yield from self.pick_piece_1()
        goal_1 = np.array([base[0], base[1], table + 0.051 + 0.002])
        yield from self.insert("piece_1", goal_1, base_top + self.clearance + 0.051, base_yaw, 4)

        # piece 2 (legs 0.08 m tall, origin 0.08 above its bottom) over the ridge (top 0.102 above the table)
        yield from self.pick_piece_2()
        piece_1, piece_1_yaw = self.piece("piece_1")
        goal_2 = np.array([piece_1[0], piece_1[1], base_top + 0.08 + 0.002])
        ridge_top = piece_1[2] + 0.051
        yield from self.insert("piece_2", goal_2, ridge_top + self.clearance + 0.08, piece_1_yaw, 2)
        yield from self.lift_to(self.target[0][2] + 0.03, settle=20)
