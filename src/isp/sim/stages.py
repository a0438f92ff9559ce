"""How far an episode got in a multi-stage task: the furthest stage and the closest approach.

A stage function reads the robosuite env's current state and returns ``(stage, distance)``: the
index of the stage the simulator is in now (0 = none of them) and the horizontal distance in metres
between the carried object and its target while the object is lifted or on the target (else None).

``stack_d1`` (A = the cube to stack, B = the one under it):

    1 grasped   the gripper holds A (robosuite's grasp check)
    2 lifted    A at least 4 cm above the table (the success test's margin)
    3 over B    A lifted and within 2 cm of B's centre horizontally
    4 touching  A touching B while lifted
    5 success   A on B, touching, not grasped

``square_d2`` (the square nut onto the square peg):

    1 grasped   the gripper holds the nut
    2 lifted    held, its centre more than 5 cm above the table (4 cm above where it rests)
    3 over peg  the nut's centre above the peg's top and within 3 cm of its axis in x and y
    4 on peg    the nut around the peg, low (robosuite's ``on_peg``: 3 cm in x and y, below 5 cm)
    5 success   on the peg and the gripper away from it

An episode that stops at stage 1 did not find or grasp the object; one that stops at 2 carried it
but did not find the target; one past 3 that fails placed or let go wrongly.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from isp.errors import ConfigError

STACK_STAGES = ("none", "grasped", "lifted", "over B", "touching", "success")
SQUARE_STAGES = ("none", "grasped", "lifted", "over peg", "on peg", "success")
OVER_B_M = 0.02
PEG_WINDOW_M = 0.03  # robosuite's on_peg window in x and y
NUT_LIFTED_M = 0.05  # above the table: on_peg's height limit, 4 cm above the resting nut's centre

StageFunction = Callable[[Any], tuple[int, float | None]]


def stack_stage(task: Any) -> tuple[int, float | None]:
    """The ``stack_d1`` stage of robosuite ``Stack`` env ``task`` now, and A's horizontal distance to B."""
    a = np.array(task.sim.data.body_xpos[task.cubeA_body_id])
    b = np.array(task.sim.data.body_xpos[task.cubeB_body_id])
    distance = float(np.linalg.norm(a[:2] - b[:2]))
    if task._check_success():
        return 5, distance
    if not task._check_cubeA_lifted():
        return int(task._check_grasp(gripper=task.robots[0].gripper, object_geoms=task.cubeA)), None
    if task.check_contact(task.cubeA, task.cubeB):
        return 4, distance
    return (3 if distance < OVER_B_M else 2), distance


def square_stage(task: Any) -> tuple[int, float | None]:
    """The ``square_d2`` stage of robosuite ``NutAssemblySquare`` env ``task`` now, and the nut's
    horizontal distance to the square peg. "Lifted" needs the grasp: the reset drops the nut from
    2 cm above the table, and a falling nut is not a lifted one."""
    nut = np.array(task.sim.data.body_xpos[task.obj_body_id[task.nuts[0].name]])
    peg = np.array(task.sim.data.body_xpos[task.peg1_body_id])
    peg_half_height = float(task.sim.model.geom_size[task.sim.model.body_geomadr[task.peg1_body_id]][2])  # its box
    distance = float(np.linalg.norm(nut[:2] - peg[:2]))
    if task._check_success():
        return 5, distance
    if task.on_peg(nut, 0):
        return 4, distance
    if bool(np.all(np.abs(nut[:2] - peg[:2]) < PEG_WINDOW_M)) and nut[2] > peg[2] + peg_half_height:
        return 3, distance
    grasped = bool(task._check_grasp(gripper=task.robots[0].gripper, object_geoms=task.nuts[0]))
    if grasped and nut[2] > task.table_offset[2] + NUT_LIFTED_M:
        return 2, distance
    return int(grasped), None


TASK_STAGES: dict[str, tuple[tuple[str, ...], StageFunction]] = {
    "stack_d1": (STACK_STAGES, stack_stage),
    "square_d2": (SQUARE_STAGES, square_stage),
}


def task_stages(task_name: str) -> tuple[tuple[str, ...], StageFunction]:
    """(stage names, stage function) of ``task_name``; a ConfigError names the tasks that have stages."""
    if task_name not in TASK_STAGES:
        raise ConfigError(f"task {task_name!r} has no stages (tasks with stages: {', '.join(sorted(TASK_STAGES))})")
    return TASK_STAGES[task_name]
