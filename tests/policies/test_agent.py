"""PolicyAgent: observation history at consecutive steps, frame checks."""

import numpy as np
import pytest
import torch
from test_config_and_checkpoints import LinearPolicy  # noqa: F401  (registers test_linear)

from isp.policies import base
from isp.policies.agent import PolicyAgent


def _frame(value: float) -> dict[str, np.ndarray]:
    return {
        "image": np.full((8, 8, 3), int(value), dtype=np.uint8),
        "eef_pos": np.full(3, value, dtype=np.float64),
        "eef_quat": np.array([0.0, 0.0, 0.0, 1.0]),
        "gripper_qpos": np.zeros(2),
    }


def test_history_holds_the_last_frames_and_pads_with_the_first():
    policy = base.make_policy("test_linear", preset="tiny", n_obs_steps=3)
    agent = PolicyAgent(policy)
    agent.observe(_frame(1))
    obs = agent.observation()
    assert obs["eef_pos"][0, :, 0].tolist() == [1, 1, 1]
    agent.observe(_frame(2))
    actions = agent.act(_frame(3))
    assert actions.shape == (policy.config.n_action_steps, 10)
    assert agent.observation()["eef_pos"][0, :, 0].tolist() == [1, 2, 3]
    agent.observe(_frame(4))
    assert agent.observation()["eef_pos"][0, :, 0].tolist() == [2, 3, 4]
    assert agent.observation()["image"].dtype == torch.uint8
    agent.reset()
    assert len(agent.history) == 0


@pytest.mark.parametrize(
    "key, value, match",
    [
        ("image", np.zeros((8, 8, 3), dtype=np.float32), "uint8"),
        ("eef_pos", np.zeros(2), "shape"),
        ("eef_quat", np.array([np.nan, 0, 0, 1.0]), "NaN"),
    ],
)
def test_bad_frames_are_refused(key, value, match):
    agent = PolicyAgent(base.make_policy("test_linear", preset="tiny"))
    frame = dict(_frame(1), **{key: value})
    with pytest.raises(ValueError, match=match):
        agent.act(frame)


def test_camera_pipeline_runs_on_every_frame_before_the_history():
    from isp.data.camera import CameraPipeline

    camera = CameraPipeline(crop=12, resize=9)
    agent = PolicyAgent(base.make_policy("test_linear", preset="tiny", n_obs_steps=2), camera=camera)
    raw = np.random.default_rng(0).integers(0, 256, (16, 16, 3), dtype=np.uint8)
    agent.observe(dict(_frame(1), image=raw))
    agent.act(dict(_frame(2), image=raw[::-1].copy()))
    images = agent.observation()["image"][0].permute(0, 2, 3, 1).numpy()
    assert images.shape == (2, 9, 9, 3)
    np.testing.assert_array_equal(images[0], camera(raw))
    np.testing.assert_array_equal(images[1], camera(raw[::-1].copy()))
