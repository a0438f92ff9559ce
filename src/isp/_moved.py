"""Old module paths of the package: each still imports (with a ``DeprecationWarning`` naming the new
path), or, where a module was split, fails with an ``ImportError`` that says where its parts went.

A module moved as a whole is an alias: ``import isp.sim.tasks_coffee`` returns the module object of
``isp.sim.tasks.coffee_d2`` itself (so classes, and robosuite's registration of them by class name,
are the same). :func:`install` puts the finder in front of ``sys.meta_path``; ``isp/__init__.py``
calls it, so it is in place before any ``isp.*`` submodule is looked up.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings
from types import ModuleType

#: old module -> the module it is now
RENAMED: dict[str, str] = {
    # sim: one module per task under sim/tasks/ and sim/experts/, with the same stems
    "isp.sim.tabletop": "isp.sim.tasks.tabletop",
    "isp.sim.cabinet": "isp.sim.tasks.cabinet",
    "isp.sim.tasks_threading": "isp.sim.tasks.threading_d0",
    "isp.sim.tasks_three_piece": "isp.sim.tasks.three_piece_assembly_d0",
    "isp.sim.tasks_hammer": "isp.sim.tasks.hammer_cleanup_d1",
    "isp.sim.tasks_coffee": "isp.sim.tasks.coffee_d2",
    "isp.sim.tasks_mug": "isp.sim.tasks.mug_cleanup_d1",
    "isp.sim.tasks_coffee_preparation": "isp.sim.tasks.coffee_preparation_d1",
    "isp.sim.tasks_kitchen": "isp.sim.tasks.kitchen_d1",
    "isp.sim.experts.hammer_expert": "isp.sim.experts.hammer_cleanup_d1",
    "isp.sim.experts.threading_expert": "isp.sim.experts.threading_d0",
    "isp.sim.experts.three_piece_expert": "isp.sim.experts.three_piece_assembly_d0",
    "isp.sim.experts.coffee_expert": "isp.sim.experts.coffee_d2",
    "isp.sim.experts.mug_expert": "isp.sim.experts.mug_cleanup_d1",
    "isp.sim.experts.coffee_preparation_expert": "isp.sim.experts.coffee_preparation_d1",
    "isp.sim.experts.kitchen_expert": "isp.sim.experts.kitchen_d1",
    # cli_<command>.py for every command of `isp`
    "isp.data.cli": "isp.data.cli_data",
    "isp.sim.cli": "isp.sim.cli_generate",
    "isp.sim.cli_convert": "isp.sim.cli_convert_delta",
    "isp.serve.cli": "isp.serve.cli_serve",
    # train: names that say what each module holds
    "isp.train.checkpoints": "isp.train.checkpoint_dirs",
    "isp.train.checkpointing": "isp.train.resume",
    "isp.train.evaluation": "isp.train.checkpoint_eval",
    # policies: the sampler base beside the Diffusion Policy baseline
    "isp.policies.diffusion": "isp.policies.diffusion_base",
}

#: old module -> where its parts went (importing it raises ImportError with this)
SPLIT: dict[str, str] = {
    "isp.sim.experts.tasks": (
        "PrimitiveExpert, CubeExpert and NutExpert are in isp.sim.experts.primitives; each task's expert "
        "is in isp.sim.experts.<task> (LiftExpert in isp.sim.experts.lift, StackExpert in "
        "isp.sim.experts.stack_d1, StackThreeExpert in isp.sim.experts.stack_three_d1, SquareExpert in "
        "isp.sim.experts.square_d2, NutAssemblyExpert in isp.sim.experts.nut_assembly_d0, PickPlaceExpert "
        "in isp.sim.experts.pick_place_d0)"
    ),
}


class _Alias(importlib.abc.Loader):
    def __init__(self, new: str):
        self.new = new

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        return importlib.import_module(self.new)

    def exec_module(self, module: ModuleType) -> None:
        pass


class _MovedFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname: str, path=None, target=None) -> importlib.machinery.ModuleSpec | None:
        if fullname in SPLIT:
            raise ImportError(f"{fullname} was split: {SPLIT[fullname]}", name=fullname)
        if fullname not in RENAMED:
            return None
        new = RENAMED[fullname]
        warnings.warn(f"{fullname} is now {new}; import it from there", DeprecationWarning, stacklevel=2)
        return importlib.machinery.ModuleSpec(fullname, _Alias(new))


def install() -> None:
    """Put the finder of old paths first on ``sys.meta_path`` (once)."""
    if not any(isinstance(finder, _MovedFinder) for finder in sys.meta_path):
        sys.meta_path.insert(0, _MovedFinder())
