"""Pushes: demonstrations that show how to come back to the expert's path (DART-style noise).

A policy trained on clean demos only sees the states of the expert's path; in closed loop its small
errors take it off that path, where it has no data, and they compound (Laskey et al., 2017, DART).
A push holds the scripted expert for ``k`` steps and moves its *executed* command by a horizontal
offset ``d``, while the recorded action is the command the expert gave when the push began:

    recorded_t = a_s,     executed_t = a_s + (d, 0, ..., 0)     for t = s .. s + k - 1,

then the expert goes on from where it was. The arm is pushed off the path and pulled back to it, and
every observation of that excursion is labelled with the absolute target the expert wanted, i.e.
the correction. The expert does not read the scene during a push (it is not called), and it waits
for the arm to be still before it next measures it, so no recorded command depends on a push.
Pushes only start while the gripper is commanded open: a grasp is never disturbed.

A start offset moves the hand, before anything is recorded, to a random pose near its reset pose
(horizontally uniform in a disc of radius ``start_offset_m``, vertically within half of it), so
the demos leave from different places: where the object is cannot be read from where the hand is
and the path it has taken, only from the image, and the first steps show views with the object off
the image centre labelled with the way to it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from isp.errors import ISPError


@dataclass(frozen=True)
class PushConfig:
    """How often and how far the executed command is pushed.

    Attributes:
        probability: chance that a push starts at a step with the gripper open (0 = clean demos).
        min_offset_m, max_offset_m: range of the push's horizontal offset (uniform magnitude,
            uniform direction).
        min_steps, max_steps: range of its duration in control steps (uniform).
        start_offset_m: radius of the random start offset (0 = the reset pose).
    """

    probability: float = 0.0
    min_offset_m: float = 0.01
    max_offset_m: float = 0.03
    min_steps: int = 3
    max_steps: int = 8
    start_offset_m: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.probability <= 1.0:
            raise ISPError(f"push probability must be in [0, 1], got {self.probability}")
        if not 0.0 <= self.min_offset_m <= self.max_offset_m:
            raise ISPError(f"push offsets: need 0 <= min ({self.min_offset_m}) <= max ({self.max_offset_m})")
        if not 1 <= self.min_steps <= self.max_steps:
            raise ISPError(f"push steps: need 1 <= min ({self.min_steps}) <= max ({self.max_steps})")
        if not 0.0 <= self.start_offset_m <= 0.2:
            raise ISPError(f"start offset: need 0 <= start_offset_m <= 0.2 m, got {self.start_offset_m}")

    @property
    def enabled(self) -> bool:
        return self.probability > 0.0 or self.start_offset_m > 0.0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Push:
    offset: np.ndarray  # (3,) metres, horizontal
    steps: int


class Pusher:
    """Draws the pushes of one episode from its own generator (seeded by the episode's seed)."""

    def __init__(self, config: PushConfig, seed: int):
        self.config = config
        self.rng = np.random.default_rng([int(seed), 0x9054])

    def start_offset(self) -> np.ndarray:
        """(3,) metres: the start offset of this episode (draw it before any push)."""
        r = self.config.start_offset_m
        angle, radius = self.rng.uniform(0.0, 2 * np.pi), r * np.sqrt(self.rng.uniform())
        return np.array([radius * np.cos(angle), radius * np.sin(angle), self.rng.uniform(-r / 2, r / 2)])

    def draw(self, gripper_open: bool) -> Push | None:
        """A push starting at this step, or None (always None with the gripper closed)."""
        c = self.config
        if not (c.probability > 0.0 and gripper_open) or self.rng.random() >= c.probability:
            return None
        angle = self.rng.uniform(0.0, 2 * np.pi)
        magnitude = self.rng.uniform(c.min_offset_m, c.max_offset_m)
        steps = int(self.rng.integers(c.min_steps, c.max_steps + 1))
        return Push(magnitude * np.array([np.cos(angle), np.sin(angle), 0.0]), steps)
