"""Scripted experts, one per task: ``make_expert(env)`` -> object with ``reset()`` and ``act(frame) -> (10,)``."""

from __future__ import annotations

from isp.errors import ConfigError
from isp.sim.env import SimEnv
from isp.sim.experts.base import WaypointExpert
from isp.sim.experts.coffee_expert import CoffeeExpert
from isp.sim.experts.coffee_preparation_expert import CoffeePreparationExpert
from isp.sim.experts.hammer_expert import HammerCleanupExpert
from isp.sim.experts.kitchen_expert import KitchenExpert
from isp.sim.experts.mug_expert import MugCleanupExpert
from isp.sim.experts.tasks import (
    LiftExpert,
    NutAssemblyExpert,
    PickPlaceExpert,
    SquareExpert,
    StackExpert,
    StackThreeExpert,
)
from isp.sim.experts.threading_expert import ThreadingExpert
from isp.sim.experts.three_piece_expert import ThreePieceAssemblyExpert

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
