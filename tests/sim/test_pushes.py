"""Pushes (DART-style recovery data): drawn as configured, recorded honestly, replayable."""

import json

import h5py
import numpy as np
import pytest

from isp.errors import DatasetError, ISPError
from isp.sim.generate import GENERATION_GROUP, generate
from isp.sim.pushes import PushConfig, Pusher

CONFIG = PushConfig(probability=0.1, min_offset_m=0.01, max_offset_m=0.03, min_steps=3, max_steps=8)


def test_pusher_draws_within_the_configured_ranges():
    pusher = Pusher(CONFIG, seed=7)
    pushes = [p for p in (pusher.draw(gripper_open=True) for _ in range(2000)) if p is not None]
    assert 150 < len(pushes) < 250  # about 10% of 2000
    magnitudes = np.array([np.linalg.norm(p.offset) for p in pushes])
    assert magnitudes.min() >= 0.01 and magnitudes.max() <= 0.03
    assert all(p.offset[2] == 0.0 for p in pushes)
    assert {p.steps for p in pushes} == set(range(3, 9))
    again = Pusher(CONFIG, seed=7)
    first = next(p for p in (again.draw(True) for _ in range(100)) if p is not None)
    np.testing.assert_array_equal(first.offset, pushes[0].offset)


def test_pusher_never_pushes_a_closed_gripper_or_at_probability_zero():
    pusher = Pusher(CONFIG, seed=0)
    assert all(pusher.draw(gripper_open=False) is None for _ in range(500))
    clean = Pusher(PushConfig(), seed=0)
    assert all(clean.draw(gripper_open=True) is None for _ in range(500))


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(probability=1.5),
        dict(min_offset_m=0.05, max_offset_m=0.01),
        dict(min_steps=0),
        dict(min_steps=9, max_steps=8),
    ],
)
def test_bad_push_config_is_refused(kwargs):
    with pytest.raises(ISPError, match="push"):
        PushConfig(**kwargs)


@pytest.fixture(scope="module")
def pushed_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("pushes") / "lift_pushed.hdf5"
    summary = generate("lift", 1, path, workers=1, image_size=48, progress=False, pushes=CONFIG)
    assert summary.demos == 1
    return path


def test_pushes_hold_the_recorded_command_with_the_gripper_open(pushed_file):
    with h5py.File(pushed_file, "r") as f:
        settings = json.loads(f[GENERATION_GROUP].attrs["settings"])
        demo = f["data/demo_0"]
        offsets, actions = demo["push_offsets"][()], demo["actions_10d"][()]
    assert settings["pushes"] == CONFIG.to_dict()
    pushed = np.linalg.norm(offsets, axis=1) > 0
    # runs of equal offsets (one push follows another at once when the next is drawn right away)
    changes = np.flatnonzero(np.any(np.diff(offsets, axis=0) != 0, axis=1)) + 1
    runs = [(r[0], r[-1]) for r in np.split(np.arange(len(offsets)), changes) if pushed[r[0]]]
    assert len(runs) >= 1
    for s, e in runs:
        assert 3 <= e - s + 1 <= 8
        np.testing.assert_array_equal(actions[s : e + 1], np.broadcast_to(actions[s], (e - s + 1, 10)))
        assert actions[s, 9] == -1.0  # gripper open
    assert np.all(offsets[:, 2] == 0.0)


def test_recorded_commands_plus_offsets_replay_the_demo(pushed_file):
    """Executing actions_10d with push_offsets added reproduces the recorded observations; the
    recorded commands alone do not (the pushes moved the arm)."""
    from isp.sim.env import make_env_from_args

    with h5py.File(pushed_file, "r") as f:
        env_args, seed = f["data"].attrs["env_args"], int(f["data/demo_0"].attrs["seed"])
        demo = f["data/demo_0"]
        actions, offsets = demo["actions_10d"][()], demo["push_offsets"][()]
        eef = demo["obs/robot0_eef_pos"][()]
    env = make_env_from_args(env_args)
    try:
        for with_offsets in (True, False):
            env.reset(seed=seed)
            positions = [env.frame()["eef_pos"]]
            for t in range(len(actions) - 1):
                executed = actions[t].copy()
                if with_offsets:
                    executed[:3] += offsets[t]
                positions.append(env.step(executed)[0]["eef_pos"])
            gap = np.abs(np.asarray(positions) - eef).max()
            if with_offsets:
                assert gap < 1e-9
            else:
                assert gap > 0.005
    finally:
        env.close()


def test_resume_with_other_pushes_is_refused(tmp_path, pushed_file):
    import shutil

    path = tmp_path / "copy.hdf5"
    shutil.copy(pushed_file, path)
    with pytest.raises(DatasetError, match="different settings"):
        generate("lift", 2, path, workers=1, image_size=48, progress=False, pushes=PushConfig(probability=0.2))
    with pytest.raises(DatasetError, match="different settings"):
        generate("lift", 2, path, workers=1, image_size=48, progress=False)


def test_start_offsets_are_drawn_in_their_disc_and_refused_out_of_range():
    config = PushConfig(start_offset_m=0.04)
    assert config.enabled and not PushConfig().enabled
    offsets = np.array([Pusher(config, seed).start_offset() for seed in range(300)])
    assert np.linalg.norm(offsets[:, :2], axis=1).max() <= 0.04 and np.abs(offsets[:, 2]).max() <= 0.02
    assert np.linalg.norm(offsets[:, :2], axis=1).mean() > 0.02  # uniform in the disc, not bunched at 0
    np.testing.assert_array_equal(Pusher(config, 5).start_offset(), offsets[5])
    assert all(Pusher(config, 0).draw(gripper_open=True) is None for _ in range(200))  # no pushes at probability 0
    with pytest.raises(ISPError, match="start offset"):
        PushConfig(start_offset_m=-0.01)


def test_a_start_offset_demo_starts_off_the_reset_pose_succeeds_and_replays(tmp_path):
    from isp.sim.env import make_env_from_args

    config = PushConfig(start_offset_m=0.04)
    path = tmp_path / "lift_offset.hdf5"
    assert generate("lift", 1, path, workers=1, image_size=48, progress=False, pushes=config).demos == 1
    with h5py.File(path, "r") as f:
        env_args, seed = f["data"].attrs["env_args"], int(f["data/demo_0"].attrs["seed"])
        demo = f["data/demo_0"]
        actions, states, eef = demo["actions_10d"][()], demo["states"][()], demo["obs/robot0_eef_pos"][()]
        assert json.loads(f[GENERATION_GROUP].attrs["settings"])["pushes"] == config.to_dict()
    env = make_env_from_args(env_args)
    try:
        reset_pos = env.reset(seed=seed)["eef_pos"]
        expected = Pusher(config, seed).start_offset()
        assert np.linalg.norm(eef[0] - (reset_pos + expected)) < 0.005  # the hand went where it was sent
        assert np.linalg.norm(eef[0] - reset_pos) > 0.003 or np.linalg.norm(expected) < 0.005
        # the recording starts from the moved hand, so replay starts from the first recorded state (the
        # arm is still settling there: robosuite's observation lags the state by a physics sub-step)
        env.reset_to(states[0])
        positions = [env.frame()["eef_pos"]]
        for t in range(len(actions) - 1):
            positions.append(env.step(actions[t])[0]["eef_pos"])
        assert np.abs(np.asarray(positions) - eef).max() < 2e-3
        env.step(actions[-1])
        assert env.is_success()
    finally:
        env.close()
