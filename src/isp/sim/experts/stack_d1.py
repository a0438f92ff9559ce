"""Scripted expert of Stack D1: cube A onto cube B."""

from __future__ import annotations

from collections.abc import Iterator

from isp.sim.experts.base import Move
from isp.sim.experts.primitives import CubeExpert


class StackExpert(CubeExpert):
    def plan(self) -> Iterator[Move]:
        yield from self.stack_on("cubeA", "cubeB", carry_z=0.95)
        yield from self.lift_to(self.target[0][2] + 0.05, settle=20)
