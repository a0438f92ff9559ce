"""Scripted experts, one per task: ``make_expert(env)`` -> object with ``reset()`` and ``act(frame) -> (10,)``.

Each task's expert is in the module of the task's name (``isp.sim.experts.stack_d1`` beside
``isp.sim.tasks.stack_d1``); :data:`EXPERTS` ties each task name to its expert class. Shared skills:
``base`` (the waypoint follower), ``primitives`` (grasp, carry, release; cubes and nuts) and
``cabinet`` (the drawer).
"""

from __future__ import annotations

from isp.errors import ConfigError
from isp.sim.env import SimEnv
from isp.sim.experts.base import WaypointExpert
from isp.sim.experts.coffee_d2 import CoffeeExpert
from isp.sim.experts.coffee_preparation_d1 import CoffeePreparationExpert
from isp.sim.experts.hammer_cleanup_d1 import HammerCleanupExpert
from isp.sim.experts.kitchen_d1 import KitchenExpert
from isp.sim.experts.lift import LiftExpert
from isp.sim.experts.mug_cleanup_d1 import MugCleanupExpert
from isp.sim.experts.nut_assembly_d0 import NutAssemblyExpert
from isp.sim.experts.pick_place_d0 import PickPlaceExpert
from isp.sim.experts.square_d2 import SquareExpert
from isp.sim.experts.stack_d1 import StackExpert
from isp.sim.experts.stack_three_d1 import StackThreeExpert
from isp.sim.experts.threading_d0 import ThreadingExpert
from isp.sim.experts.three_piece_assembly_d0 import ThreePieceAssemblyExpert

EXPERTS: dict[str, type[WaypointExpert]] = {
    "lift": LiftExpert,
    "stack_d1": StackExpert,
    "stack_three_d1": StackThreeExpert,
    "square_d2": SquareExpert,
    "nut_assembly_d0": NutAssemblyExpert,
    "pick_place_d0": PickPlaceExpert,
    "threading_d0": ThreadingExpert,
    "three_piece_assembly_d0": ThreePieceAssemblyExpert,
    "hammer_cleanup_d1": HammerCleanupExpert,
    "coffee_d2": CoffeeExpert,
    "mug_cleanup_d1": MugCleanupExpert,
    "coffee_preparation_d1": CoffeePreparationExpert,
    "kitchen_d1": KitchenExpert,
}


def make_expert(env: SimEnv) -> WaypointExpert:
    if env.task not in EXPERTS:
        raise ConfigError(f"no scripted expert for task {env.task!r}; experts exist for: {', '.join(EXPERTS)}")
    return EXPERTS[env.task](env)


__all__ = ["EXPERTS", "WaypointExpert", "make_expert"]
