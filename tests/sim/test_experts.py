import pytest

from isp.sim.env import make_env
from isp.sim.experts import make_expert


def run_expert(task, seeds):
    env = make_env(task, render=False)
    expert = make_expert(env)
    results = []
    try:
        for seed in seeds:
            env.reset(seed=seed)
            expert.reset()
            success = False
            for _ in range(env.horizon):
                _, _, done, info = env.step(expert.act())
                success = info["success"]
                if done:
                    break
            results.append(success)
    finally:
        env.close()
    return results


@pytest.mark.parametrize("task", ["lift", "stack_d1"])
def test_expert_succeeds(task):
    assert run_expert(task, [0, 1]) == [True, True]


@pytest.mark.slow
@pytest.mark.parametrize(
    "task, seeds", [("stack_three_d1", [0, 1]), ("square_d2", [0, 1]), ("nut_assembly_d0", [0]), ("pick_place_d0", [1])]
)
def test_expert_succeeds_slow_tasks(task, seeds):
    # the success rates over 50 seeds are measured by the evaluation runner, not here
    assert all(run_expert(task, seeds))


def test_expert_steps_are_small():
    import numpy as np

    from isp.geometry.rotations import rot6d_to_matrix
    from isp.sim.experts.base import rotation_angle

    env = make_env("stack_d1", render=False)
    try:
        env.reset(seed=3)
        expert = make_expert(env)
        expert.reset()
        previous = env.current_action()
        for _ in range(60):
            action = expert.act()
            assert np.linalg.norm(action[:3] - previous[:3]) <= 0.015 + 1e-9
            angle = rotation_angle(rot6d_to_matrix(previous[3:9]), rot6d_to_matrix(action[3:9]))
            assert angle <= 0.08 + 1e-9
            env.step(action)
            previous = action
    finally:
        env.close()
