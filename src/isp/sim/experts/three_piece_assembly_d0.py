"""Scripted expert of ThreePieceAssembly D0: piece 1 into the base's hole, then piece 2 over its ridge.

Piece 1 is grasped by its ridge (fingers across it, the palm above the ridge's top), piece 2 by its
handle cube. Each piece is lifted, carried fast towards its goal and slowly over the last centimetres
down to its entry height (bottom just above the hole or the ridge), lined up there by re-measuring
the piece itself (each carry corrects for the controller's tracking error and any slip in the
grasp) once the arm has stopped swaying, pushed home and released. The play is 6 mm per side for the
plate in the hole and 3 mm per side for the ridge in piece 2's slot (across the ridge; along it the
slot is open), so the tolerances before the last descent are 2.5 mm, and 1.2 mm across / 5 mm along.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from isp.sim.experts.base import Move, yaw_of
from isp.sim.experts.primitives import PrimitiveExpert

# heights (m) of grasp points above a piece's body origin (the centre of its bounding box)
RIDGE_GRASP = 0.031  # piece 1's ridge spans -0.017..+0.051; the palm is 0.031 above the grip site
HANDLE_GRASP = 0.062  # piece 2's handle spans +0.04..+0.08


class ThreePieceAssemblyExpert(PrimitiveExpert):
    keep_wrist_neutral = True
    approach = 0.05  # m above a grasp point before descending (the pieces stand alone: no need for more)
    close_steps = 10
    hover = 0.03  # m above the entry height at which a piece is carried over its goal
    clearance = 0.012  # m between a piece's bottom and what it goes into or over, at the entry height
    align_tries = 3  # corrections at the entry height
    slow_down, slow_speed = 0.05, 0.3  # the last 5 cm of a carry (down to the entry) at 30% speed
    push_speed = 0.5  # from the entry down to the goal
    settle_tol, settle_steps = 0.0005, 4  # m per step, steps in a row before aligning a carried piece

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

    def insert(
        self, name: str, goal: np.ndarray, entry: float, goal_yaw: float, order: int, tol: tuple[float, float]
    ) -> Iterator[Move]:
        """Carry the grasped piece ``name`` so that its origin ends at ``goal`` (3,) with its yaw at
        ``goal_yaw`` mod 2 pi / order; ``entry`` is the origin height at which the piece's bottom is just
        above whatever it must go into or over; ``tol`` = (across, along) the piece's local y axis (m),
        the x-y error allowed before the last descent."""
        root = getattr(self.env.robosuite_env, name).root_body
        pos, _ = self.piece(name)
        hand, _ = self.env.eef_pose()
        above = np.array([goal[0], goal[1], entry + self.hover])
        yield from self.lift_to(hand[2] + (above[2] - pos[2]))
        # fast most of the way at ``hover`` above the entry, then slowly down to it over the last
        # ``slow_down`` metres (a fast stop makes the hand sway)
        pos, _ = self.piece(name)
        distance = float(np.linalg.norm(above - pos))
        if distance > self.slow_down:
            yield from self.carry(root, above + (pos - above) * (self.slow_down / distance), goal_yaw, order)
        at_entry = np.array([goal[0], goal[1], entry])
        yield from self.carry(root, at_entry, goal_yaw, order, speed=self.slow_speed)
        for _ in range(self.align_tries):
            # carrying a piece, the hand sways slowly about its target (a period of about 2 s, up
            # to 1 cm): wait for several still steps, two can be a turning point of the sway
            yield from self.wait_still(max_steps=40, tol=self.settle_tol, still_steps=self.settle_steps)
            if self._aligned(name, goal[:2], tol):
                break
            yield from self.carry(root, at_entry, goal_yaw, order, speed=0.3)
        yield from self.carry(root, goal, goal_yaw, order, settle=4, speed=self.push_speed)
        yield from self.wait_still()
        yield from self.release(retreat=0.08)

    def _aligned(self, name: str, xy: np.ndarray, tol: tuple[float, float]) -> bool:
        """The piece's origin within ``tol`` = (across, along its local y axis) of ``xy``."""
        pos, rot = self.body_pose(getattr(self.env.robosuite_env, name).root_body)
        error = pos[:2] - xy
        along = rot[:2, 1] / max(float(np.linalg.norm(rot[:2, 1])), 1e-9)
        across = np.array([-along[1], along[0]])
        return bool(abs(error @ across) < tol[0] and abs(error @ along) < tol[1])

    def half_height(self, name: str) -> float:
        return float(getattr(self.env.robosuite_env, name).total_size[2])

    def plan(self) -> Iterator[Move]:
        base, base_yaw = self.piece("base")
        base_top = base[2] + self.half_height("base")
        table = base[2] - self.half_height("base")
        h1, h2 = self.half_height("piece_1"), self.half_height("piece_2")

        # piece 1 into the hole, its plate onto the table
        yield from self.pick_piece_1()
        goal_1 = np.array([base[0], base[1], table + h1 + 0.002])
        yield from self.insert("piece_1", goal_1, base_top + self.clearance + h1, base_yaw, 4, tol=(0.0025, 0.0025))

        # piece 2's slot over piece 1's ridge (the top of piece 1), its legs onto the base
        yield from self.pick_piece_2()
        piece_1, piece_1_yaw = self.piece("piece_1")
        goal_2 = np.array([piece_1[0], piece_1[1], base_top + h2 + 0.002])
        ridge_top = piece_1[2] + h1
        yield from self.insert("piece_2", goal_2, ridge_top + self.clearance + h2, piece_1_yaw, 2, tol=(0.0012, 0.005))
        yield from self.lift_to(self.target[0][2] + 0.03, settle=20)
