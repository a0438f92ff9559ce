"""The task stages of isp.sim.stages, read from states set by hand (no policy, no stepping)."""

import numpy as np
import pytest

from isp.errors import ConfigError
from isp.sim.env import make_env
from isp.sim.stages import SQUARE_STAGES, STACK_STAGES, square_stage, stack_stage, task_stages


def _place(task, joint: str, position) -> None:
    """Put a free-jointed object at ``position`` (identity orientation) and recompute the state."""
    task.sim.data.set_joint_qpos(joint, np.concatenate([np.asarray(position, float), [1.0, 0.0, 0.0, 0.0]]))
    task.sim.forward()


def _task_at_reset(name: str):
    """The robosuite env of ``name`` reset with seed 5 (no rendering); closed after the test."""
    env = make_env(name, render=False)
    env.reset(seed=5)
    yield env.robosuite_env
    env.close()


@pytest.fixture
def square():
    yield from _task_at_reset("square_d2")


@pytest.fixture
def stack():
    yield from _task_at_reset("stack_d1")


def test_square_stages(square, monkeypatch):
    joint = square.nuts[0].joints[0]
    peg = np.array(square.sim.data.body_xpos[square.peg1_body_id])
    table = square.table_offset[2]
    assert square_stage(square) == (0, None)  # dropped by the reset from 2 cm: in the air, not lifted
    _place(square, joint, [peg[0] + 0.2, peg[1], table + 0.08])
    assert square_stage(square) == (0, None)  # high but not held
    held = {"now": True}
    monkeypatch.setattr(square, "_check_grasp", lambda **kwargs: held["now"])  # robosuite's contact test
    stage, distance = square_stage(square)
    assert SQUARE_STAGES[stage] == "lifted" and distance == pytest.approx(0.2, abs=1e-6)
    _place(square, joint, [peg[0] + 0.2, peg[1], table + 0.04])
    assert square_stage(square) == (1, None)  # held, low
    _place(square, joint, [peg[0] + 0.02, peg[1] - 0.02, peg[2] + 0.12])
    assert SQUARE_STAGES[square_stage(square)[0]] == "over peg"
    _place(square, joint, [peg[0] + 0.04, peg[1], peg[2] + 0.12])  # outside the 3 cm window
    assert SQUARE_STAGES[square_stage(square)[0]] == "lifted"
    _place(square, joint, [peg[0] + 0.02, peg[1], peg[2] + 0.05])  # within the window, below the top
    assert SQUARE_STAGES[square_stage(square)[0]] == "lifted"
    held["now"] = False
    _place(square, joint, [peg[0], peg[1], table + 0.02])  # around the peg, the gripper far away
    assert SQUARE_STAGES[square_stage(square)[0]] == "success"
    monkeypatch.setattr(square, "_check_success", lambda: False)  # as if the gripper were still at the nut
    assert SQUARE_STAGES[square_stage(square)[0]] == "on peg"


def test_stack_stages(stack):
    joint = stack.cubeA.joints[0]
    b = np.array(stack.sim.data.body_xpos[stack.cubeB_body_id])
    assert stack_stage(stack) == (0, None)
    _place(stack, joint, [b[0] + 0.015, b[1], b[2] + 0.1])
    stage, distance = stack_stage(stack)
    assert STACK_STAGES[stage] == "over B" and distance == pytest.approx(0.015, abs=1e-6)
    _place(stack, joint, [b[0] + 0.03, b[1], b[2] + 0.1])
    assert STACK_STAGES[stack_stage(stack)[0]] == "lifted"
    _place(
        stack, joint, [b[0], b[1], b[2] + stack.cubeA.size[2] + stack.cubeB.size[2] - 1e-4]
    )  # resting on B, touching it
    assert STACK_STAGES[stack_stage(stack)[0]] == "success"


def test_unknown_task_has_no_stages():
    assert task_stages("stack_d1") == (STACK_STAGES, stack_stage)
    with pytest.raises(ConfigError, match="'lift' has no stages"):
        task_stages("lift")
