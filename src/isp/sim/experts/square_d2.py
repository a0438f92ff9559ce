"""Scripted expert of Square D2: the square nut onto its peg."""

from __future__ import annotations

from collections.abc import Iterator

from isp.sim.experts.base import Move
from isp.sim.experts.primitives import NutExpert


class SquareExpert(NutExpert):
    def plan(self) -> Iterator[Move]:
        env = self.env.robosuite_env
        yield from self.nut_on_peg(env.nuts[0], "peg1", 4)
        yield from self.lift_to(self.target[0][2] + 0.05, settle=20)
