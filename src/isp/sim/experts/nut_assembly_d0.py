"""Scripted expert of Nut Assembly D0: the square nut onto its peg, then the round nut onto its."""

from __future__ import annotations

from collections.abc import Iterator

from isp.sim.experts.base import Move
from isp.sim.experts.primitives import NutExpert


class NutAssemblyExpert(NutExpert):
    def plan(self) -> Iterator[Move]:
        env = self.env.robosuite_env
        yield from self.nut_on_peg(env.nuts[0], "peg1", 4)
        yield from self.nut_on_peg(env.nuts[1], "peg2", 0)
        yield from self.lift_to(self.target[0][2] + 0.05, settle=20)
