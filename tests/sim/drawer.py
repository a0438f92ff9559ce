"""Cabinet tasks (HammerCleanup, MugCleanup): put an object into the drawer; the cabinet pose in the task state."""

import numpy as np
import pytest

from isp.errors import ConfigError


def place_in_drawer(env, joint: str, drawer_q: float, local, quat_wxyz, settle_steps: int) -> None:
    """Drawer slide at ``drawer_q``; the free ``joint``'s body at ``local`` (3,) in the drawer frame with
    orientation ``quat_wxyz`` (world); then hold the arm still for ``settle_steps`` steps."""
    e = env.robosuite_env
    sim = e.sim
    sim.data.qpos[e.drawer_qpos_addr] = drawer_q
    sim.forward()
    pos = np.array(sim.data.body_xpos[e.drawer_body_id])
    rot = np.array(sim.data.body_xmat[e.drawer_body_id]).reshape(3, 3)
    sim.data.set_joint_qpos(joint, np.concatenate([pos + rot @ np.asarray(local), np.asarray(quat_wxyz)]))
    sim.data.qvel[:] = 0.0
    sim.forward()
    env.reset_to(env.get_state())
    hold = env.current_action()
    for _ in range(settle_steps):
        env.step(hold)


def assert_reset_to_restores_the_cabinet_pose(env, error_match: str):
    """reset_to(state, task_state) brings back seed 3's cabinet pose after seed 4's; a task state
    without ``cabinet_pose`` fails with ``error_match``. Returns seed 3's (state, task_state)."""
    env.reset(seed=3)
    state, task = env.get_state(), env.task_state()
    env.reset(seed=4)
    assert not np.allclose(env.task_state()["cabinet_pose"], task["cabinet_pose"])
    env.reset_to(state, task)
    np.testing.assert_array_equal(env.task_state()["cabinet_pose"], task["cabinet_pose"])
    np.testing.assert_array_equal(env.get_state(), state)
    with pytest.raises(ConfigError, match=error_match):
        env.reset_to(state, {"peg_pose": np.zeros(4)})
    return state, task
