"""Threading D0: initial distribution within MimicGen's ranges, the success check, the scripted expert."""

import numpy as np
import pytest

from isp.sim.env import make_env
from isp.sim.tasks import TASKS


def _yaw(quat_wxyz: np.ndarray) -> float:
    w, x, y, z = quat_wxyz
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


@pytest.fixture(scope="module")
def env():
    env = make_env("threading_d0", render=False)
    yield env
    env.close()


def _set_needle(env, pos: np.ndarray, yaw: float) -> None:
    """Put the needle's body at ``pos`` with yaw ``yaw`` (at rest) and recompute positions."""
    task = env.robosuite_env
    joint = task.needle.joints[0]
    task.sim.data.set_joint_qpos(joint, np.concatenate([pos, [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]]))
    task.sim.data.set_joint_qvel(joint, np.zeros(6))
    task.sim.forward()


def test_registered_with_mimicgen_horizon():
    spec = TASKS["threading_d0"]
    assert (spec.env_name, spec.horizon, spec.tier) == ("Threading_D0", 400, 2)


def test_initial_distribution_in_mimicgen_ranges(env):
    task = env.robosuite_env
    needles = []
    for seed in range(8):
        env.reset(seed=seed)
        data = task.sim.data
        needle = data.body_xpos[task.obj_body_id["needle"]] - task.table_offset
        tripod = data.body_xpos[task.obj_body_id["tripod"]] - task.table_offset
        needle_yaw = _yaw(data.body_xquat[task.obj_body_id["needle"]])
        assert -0.2 <= needle[0] <= -0.05 and 0.15 <= needle[1] <= 0.25, needle
        assert -2 * np.pi / 3 <= needle_yaw <= -np.pi / 3, needle_yaw
        assert needle[2] == pytest.approx(0.02)  # the handle on the table
        np.testing.assert_allclose(tripod, [0.0, -0.15, 0.101], atol=1e-9)  # fixed, legs 1 mm above the table
        assert _yaw(data.body_xquat[task.obj_body_id["tripod"]]) == pytest.approx(np.pi / 2)
        np.testing.assert_allclose(env.last_obs["needle_pos"], data.body_xpos[task.obj_body_id["needle"]])
        assert not env.is_success()
        needles.append([*needle[:2], needle_yaw])
    assert np.ptp(np.array(needles), axis=0).min() > 0.02  # the needle really is re-drawn


def test_success_needs_the_bar_centre_in_the_ring(env):
    env.reset(seed=0)
    task = env.robosuite_env
    ring = task.ring_center()
    np.testing.assert_allclose(ring[:2], [0.0, -0.15], atol=1e-6)  # hole axis along world y, ring at the tripod
    # needle yaw 0: its bar runs along world y, the tip (-y) through the hole; bar centre at body - 0.02 y
    _set_needle(env, ring + [0.0, 0.02, 0.0], 0.0)
    np.testing.assert_allclose(task.needle_center(), ring, atol=1e-9)
    assert env.is_success() and task.reward() == 1.0
    _set_needle(env, ring + [0.0, 0.02 + 0.008, 0.004], 0.0)  # a little off-centre, still inside
    assert env.is_success()
    # near misses: bar centre 15 mm short of the ring along its axis; the bar beside the ring
    _set_needle(env, ring + [0.0, 0.02 + 0.015, 0.0], 0.0)
    assert not env.is_success() and task.reward() == 0.0
    _set_needle(env, ring + [0.0, 0.02, 0.013], 0.0)
    assert not env.is_success()


def _bar_touches_ring(env) -> bool:
    task = env.robosuite_env
    ring = set(task.ring_geom_ids.tolist())
    data = task.sim.data
    return any(
        {int(c.geom1), int(c.geom2)} & ring and task.needle_geom_id in (int(c.geom1), int(c.geom2))
        for c in data.contact[: data.ncon]
    )


def test_the_hole_leaves_3mm_around_the_bar(env):
    """The ring is solid: a 16 mm square hole around the 10 mm bar, so the bar is free within 3 mm."""
    env.reset(seed=0)
    ring = env.robosuite_env.ring_center()
    for offset, touches in ((0.0, False), (0.002, False), (0.004, True), (-0.004, True)):
        for axis in (0, 2):  # across the hole horizontally and vertically
            shift = np.zeros(3)
            shift[axis] = offset
            _set_needle(env, ring + [0.0, 0.02, 0.0] + shift, 0.0)
            assert _bar_touches_ring(env) == touches, (offset, axis)


@pytest.mark.parametrize("seed", [3, 41])
def test_expert_threads_the_needle(env, seed):
    from isp.sim.experts import make_expert

    env.reset(seed=seed)
    expert = make_expert(env)
    expert.reset()
    for _ in range(env.horizon):
        _, _, done, info = env.step(expert.act())
        if done:
            break
    assert info["success"]
    # the tripod was not knocked over on the way
    np.testing.assert_allclose(env.robosuite_env.ring_center()[:2], [0.0, -0.15], atol=0.005)
