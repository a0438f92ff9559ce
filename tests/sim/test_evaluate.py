import functools
import json

import pytest

from isp.sim.agents import HoldAgent, ReplayAgent
from isp.sim.evaluate import evaluate


def test_replaying_demos_open_loop_scores_100_percent(lift_file, tmp_path):
    result = evaluate(functools.partial(ReplayAgent, lift_file), "lift", [0, 1], workers=1, n_videos=1, video_dir=tmp_path, progress=False)
    assert result.success_rate == 1.0
    assert [e.seed for e in result.episodes] == [0, 1] and all(e.max_reward == 1.0 for e in result.episodes)
    assert len(result.videos) == 1 and (tmp_path / "lift_seed0.mp4").stat().st_size > 1000
    assert json.loads(result.to_json())["success_rate"] == 1.0


def test_holding_still_scores_zero():
    result = evaluate(HoldAgent, "lift", [0, 1], workers=1, env_kwargs={"horizon": 20}, progress=False)
    assert result.success_rate == 0.0
    assert [e.steps for e in result.episodes] == [20, 20]


@pytest.mark.slow
def test_parallel_workers_give_the_same_scores(lift_file):
    result = evaluate(functools.partial(ReplayAgent, lift_file), "lift", [1, 0], workers=2, progress=False)
    assert result.success_rate == 1.0 and [e.seed for e in result.episodes] == [1, 0]


def test_bad_agent_output_is_reported():
    class Bad:
        def reset(self):
            pass

        def act(self, frame):
            return [[0.0] * 7]

    with pytest.raises(ValueError, match=r"shape \(1, 7\)"):
        evaluate(Bad, "lift", [0], workers=1, progress=False)
