"""The package's layout: every task has a task module and an expert module of the same stem, the
task and expert registries name the same tasks, no two modules of ``isp`` import each other (directly
or round a loop, counting imports inside functions too), the doors of docs/design open one way
(``data`` and ``sim`` never import models or the trainer), and old module paths still import or
say where their parts went."""

from __future__ import annotations

import ast
import importlib
import sys
import warnings
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "isp"
SHARED_SCENE = {"tabletop", "cabinet"}  # sim/tasks/: scene pieces used by several tasks
SHARED_SKILLS = {"base", "primitives", "cabinet"}  # sim/experts/: skills used by several experts


def _stems(folder: Path) -> set[str]:
    return {p.stem for p in folder.glob("*.py") if p.stem != "__init__"}


def test_each_task_has_a_task_module_and_an_expert_module_of_its_name():
    from isp.sim.experts import EXPERTS
    from isp.sim.tasks import TASKS

    assert set(EXPERTS) == set(TASKS)
    assert _stems(PACKAGE / "sim" / "tasks") - SHARED_SCENE == set(TASKS)
    assert _stems(PACKAGE / "sim" / "experts") - SHARED_SKILLS == set(TASKS)
    for name, spec in TASKS.items():
        assert spec.module == f"isp.sim.tasks.{name}"
        assert EXPERTS[name].__module__ == f"isp.sim.experts.{name}"


def _module_name(path: Path) -> str:
    parts = path.relative_to(SRC).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _import_graph() -> dict[str, set[str]]:
    """module -> the ``isp`` modules it imports anywhere in its body (relative imports resolved)."""
    paths = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in paths.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parent = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join(parent + ([base] if base else []))
                targets = [base] + [f"{base}.{alias.name}" for alias in node.names]
            else:
                continue
            deps.update(t for t in targets if t in paths and t != name)
        graph[name] = deps
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_import_cycles_among_modules():
    assert _cycles(_import_graph()) == []


def test_data_and_sim_import_no_models_and_no_trainer():
    forbidden = ("isp.nn", "isp.policies", "isp.train", "isp.serve")
    wrong = [
        f"{module} -> {dep}"
        for module, deps in _import_graph().items()
        if module.startswith(("isp.data", "isp.sim", "isp.geometry"))
        for dep in sorted(deps)
        if dep.startswith(forbidden)
    ]
    assert wrong == []


def test_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


@pytest.mark.parametrize("old", ["isp.sim.tasks_coffee", "isp.sim.experts.hammer_expert", "isp.data.cli"])
def test_a_moved_module_imports_from_its_old_path_with_a_warning(old):
    from isp._moved import RENAMED

    sys.modules.pop(old, None)  # imported by an earlier test: look it up again
    with pytest.warns(DeprecationWarning, match=RENAMED[old].replace(".", r"\.")):
        module = importlib.import_module(old)
    assert module is importlib.import_module(RENAMED[old])


def test_a_split_module_says_where_its_parts_went():
    with pytest.raises(ImportError, match=r"isp\.sim\.experts\.primitives"):
        importlib.import_module("isp.sim.experts.tasks")


def test_every_old_path_leads_to_a_module():
    from isp._moved import RENAMED

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        for old, new in RENAMED.items():
            assert importlib.import_module(old) is importlib.import_module(new), old


def test_old_class_names_of_the_task_registry_still_import():
    from isp.sim.tasks import PickPlace_D0, Square_D2, Stack_D1, StackThree_D1

    assert [c.__name__ for c in (Stack_D1, StackThree_D1, Square_D2, PickPlace_D0)] == [
        "Stack_D1",
        "StackThree_D1",
        "Square_D2",
        "PickPlace_D0",
    ]
