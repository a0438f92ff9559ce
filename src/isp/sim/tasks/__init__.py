"""The task registry: each task's name -> its robosuite class, MimicGen's horizon and its module.

The simulated tasks are MimicGen's initial-state distributions rebuilt on stock robosuite 1.5, one
module per task under ``isp.sim.tasks`` with the task's name as its stem (``stack_d1.py``,
``coffee_d2.py``, ...; its scripted expert is ``isp.sim.experts.<same stem>``). Each task is a
robosuite environment class (a stock one, or a small subclass under MimicGen's class name, so that
``env_args`` of MimicGen files name the same classes) plus MimicGen's episode horizon. Subclasses of
robosuite environments register themselves with robosuite by class name when their module is
imported (:func:`register_tasks`). ``tabletop`` and ``cabinet`` are scene pieces shared by tasks.

All randomness comes from the environment's own generator ``env.rng`` (seeded per episode by
:class:`isp.sim.env.SimEnv`), never from numpy's global state.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any

from isp.errors import ConfigError


@dataclass(frozen=True)
class TaskSpec:
    """A task name of the project -> the robosuite class, MimicGen's horizon and extra kwargs."""

    name: str
    env_name: str
    horizon: int
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    tier: int = 1
    module: str = ""  # the module that defines (and so registers) the robosuite class; "" = isp.sim.tasks.<name>

    def __post_init__(self) -> None:
        if not self.module:
            object.__setattr__(self, "module", f"{__name__}.{self.name}")


TASKS: dict[str, TaskSpec] = {
    spec.name: spec
    for spec in (
        TaskSpec("lift", "Lift", 400),
        TaskSpec("stack_d1", "Stack_D1", 400),
        TaskSpec("stack_three_d1", "StackThree_D1", 400),
        TaskSpec("square_d2", "Square_D2", 400),
        TaskSpec("nut_assembly_d0", "NutAssembly", 500),
        TaskSpec("pick_place_d0", "PickPlace_D0", 1000),
        TaskSpec("threading_d0", "Threading_D0", 400, tier=2),
        TaskSpec("three_piece_assembly_d0", "ThreePieceAssembly_D0", 500, tier=2),
        TaskSpec("hammer_cleanup_d1", "HammerCleanup_D1", 500, tier=2),
        TaskSpec("coffee_d2", "Coffee_D2", 400, tier=2),
        TaskSpec("mug_cleanup_d1", "MugCleanup_D1", 500, tier=2),
        TaskSpec("coffee_preparation_d1", "CoffeePreparation_D1", 800, tier=2),
        TaskSpec("kitchen_d1", "Kitchen_D1", 800, tier=2),
    )
}


def register_tasks() -> None:
    """Import every module that defines a task's robosuite class (robosuite registers classes by name)."""
    for module in sorted({spec.module for spec in TASKS.values()}):
        importlib.import_module(module)


def task_spec(name: str) -> TaskSpec:
    if name not in TASKS:
        raise ConfigError(f"unknown task {name!r}; known tasks: {', '.join(TASKS)}")
    return TASKS[name]


def task_for_env_name(env_name: str) -> TaskSpec:
    """The task whose robosuite class is ``env_name`` (e.g. from a dataset's env_args)."""
    for spec in TASKS.values():
        if spec.env_name == env_name:
            return spec
    raise ConfigError(
        f"environment {env_name!r} is not one of the project's tasks "
        f"({', '.join(f'{s.env_name} ({s.name})' for s in TASKS.values())})"
    )


# the classes this module defined before each task had its own module
_CLASSES = {
    "Stack_D1": "stack_d1",
    "StackThree_D1": "stack_three_d1",
    "Square_D2": "square_d2",
    "PickPlace_D0": "pick_place_d0",
}


def __getattr__(name: str) -> Any:
    if name in _CLASSES:
        return getattr(importlib.import_module(f"{__name__}.{_CLASSES[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
