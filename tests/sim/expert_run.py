"""Run a task's scripted expert for one seeded episode, checking the step limits of every action."""

from collections.abc import Callable

import numpy as np


def run_expert_in_small_steps(env, seed: int, each_step: Callable[[], None] | None = None) -> dict:
    """The expert from ``env.reset(seed)`` until done; asserts every action moves at most 1.5 cm and
    0.08 rad from the previous one; calls ``each_step()`` after every step; returns the last info."""
    from isp.geometry.rotations import rot6d_to_matrix
    from isp.sim.experts import make_expert
    from isp.sim.experts.base import rotation_angle

    expert = make_expert(env)
    env.reset(seed=seed)
    expert.reset()
    previous, info = env.current_action(), {}
    for _ in range(env.horizon):
        action = expert.act()
        assert np.linalg.norm(action[:3] - previous[:3]) <= 0.015 + 1e-9
        assert rotation_angle(rot6d_to_matrix(previous[3:9]), rot6d_to_matrix(action[3:9])) <= 0.08 + 1e-9
        _, _, done, info = env.step(action)
        if each_step is not None:
            each_step()
        previous = action
        if done:
            break
    return info


def assert_generated_demo_replays(task: str, tmp_path) -> None:
    """``isp generate`` writes one demo of ``task`` that passes ``isp data check`` and replays open loop
    to success from its seed."""
    import functools

    from isp.data import check
    from isp.sim.agents import ReplayAgent
    from isp.sim.evaluate import evaluate
    from isp.sim.generate import generate

    path = tmp_path / f"{task}.hdf5"
    assert generate(task, 1, path, workers=1, seed=0, progress=False).demos == 1
    assert check(path) == []
    result = evaluate(functools.partial(ReplayAgent, path), task, [0], workers=1, progress=False)
    assert result.success_rate == 1.0
