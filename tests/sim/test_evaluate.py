import functools
import json

import imageio.v2 as imageio
import numpy as np
import pytest

from isp.sim.agents import HoldAgent, ReplayAgent
from isp.sim.evaluate import SCENE_SIZE, VIDEO_SCALE, evaluate


def test_replaying_demos_open_loop_scores_100_percent(lift_file, tmp_path):
    result = evaluate(
        functools.partial(ReplayAgent, lift_file),
        "lift",
        [0, 1],
        workers=1,
        n_videos=1,
        video_dir=tmp_path,
        progress=False,
    )
    assert result.success_rate == 1.0
    assert [e.seed for e in result.episodes] == [0, 1] and all(e.max_reward == 1.0 for e in result.episodes)
    assert len(result.videos) == 1 and (tmp_path / "lift_seed0.mp4").stat().st_size > 1000
    assert json.loads(result.to_json())["success_rate"] == 1.0
    # the wrist view the agent sees (84 px, enlarged) with the scene camera's view of the table beside it
    frames = imageio.mimread(tmp_path / "lift_seed0.mp4", memtest=False)
    assert len(frames) == result.episodes[0].steps + 1
    assert frames[0].shape == (max(VIDEO_SCALE * 84, SCENE_SIZE), VIDEO_SCALE * 84 + SCENE_SIZE, 3)
    scene_first, scene_last = (f[:SCENE_SIZE, VIDEO_SCALE * 84 :].astype(float) for f in (frames[0], frames[-1]))
    assert np.abs(scene_last - scene_first).mean() > 1.0  # the arm moved in the scene view


def test_a_scene_view_leaves_the_wrist_images_unchanged():
    from isp.sim.env import make_env

    images = []
    for scene_size in (0, SCENE_SIZE):
        with make_env(task="lift", image_size=48, scene_size=scene_size) as env:
            frames = [env.reset(seed=3)["image"]]
            hold = env.current_action(gripper=1.0)
            for _ in range(3):
                frames.append(env.step(hold)[0]["image"])
            if scene_size:
                scene = env.scene_image()
                assert scene.shape == (SCENE_SIZE, SCENE_SIZE, 3) and scene.dtype == np.uint8
                # upright: the table (bright) fills the lower half, the background the top rows
                assert scene[-SCENE_SIZE // 4 :].mean() > scene[: SCENE_SIZE // 8].mean()
            else:
                with pytest.raises(Exception, match="without a scene view"):
                    env.scene_image()
        images.append(np.stack(frames))
    np.testing.assert_array_equal(images[0], images[1])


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
