"""Scripted expert of Lift: grasp the cube and lift it 15 cm."""

from __future__ import annotations

from collections.abc import Iterator

from isp.sim.experts.base import Move
from isp.sim.experts.primitives import CubeExpert


class LiftExpert(CubeExpert):
    def plan(self) -> Iterator[Move]:
        yield from self.pick_cube("cube")
        yield from self.lift_to(self.cube("cube")[0][2] + 0.15, settle=40)
