import json

import h5py
import numpy as np
import pytest

from isp.errors import DatasetError
from isp.sim import generate as gen
from isp.sim.generate import generate


def seeds_of(path):
    with h5py.File(path, "r") as f:
        demos = [f["data"][f"demo_{i}"] for i in range(len(f["data"]))]
        return [int(d.attrs["seed"]) for d in demos if "num_samples" in d.attrs]


def test_layout_is_robomimic(lift_file):
    with h5py.File(lift_file, "r") as f:
        data = f["data"]
        env_args = json.loads(data.attrs["env_args"])
        assert env_args["env_name"] == "Lift" and env_args["type"] == 1
        arm = env_args["env_kwargs"]["controller_configs"]["body_parts"]["right"]
        assert arm["input_type"] == "absolute" and arm["input_ref_frame"] == "world"
        assert env_args["isp"]["camera_fovy"] == 130.0 and env_args["isp"]["camera_pos"] == [0.09, 0.0, 0.03]
        total = 0
        for name in ("demo_0", "demo_1"):
            demo = data[name]
            n = int(demo.attrs["num_samples"])
            total += n
            assert demo["obs/robot0_eye_in_hand_image"].shape == (n, 84, 84, 3)
            assert demo["obs/robot0_eye_in_hand_image"].dtype == np.uint8
            assert demo["obs/robot0_eef_pos"].shape == (n, 3) and demo["obs/robot0_eef_quat"].shape == (n, 4)
            assert demo["obs/robot0_gripper_qpos"].shape == (n, 2)
            assert demo["actions"].shape == (n, 7) and demo["actions_10d"].shape == (n, 10)
            assert demo["states"].shape[0] == n and demo["rewards"].shape == (n,) and demo["dones"].shape == (n,)
            assert demo["dones"][-1] == 1 and demo["rewards"][-1] == 1.0
        assert int(data.attrs["total"]) == total
    assert seeds_of(lift_file) == [0, 1]


def test_next_obs_is_the_observation_after_each_action(lift_file, tmp_path):
    import shutil

    moved = tmp_path / "elsewhere" / "renamed.hdf5"
    moved.parent.mkdir()
    shutil.copy(lift_file, moved)  # the image mapping must survive a move and a rename
    with h5py.File(moved, "r") as f:
        demo = f["data/demo_0"]
        n = int(demo.attrs["num_samples"])
        assert set(demo["next_obs"]) == set(demo["obs"])
        for key in demo["obs"]:
            obs, nxt = demo[f"obs/{key}"][()], demo[f"next_obs/{key}"][()]
            assert nxt.shape == obs.shape and nxt.dtype == obs.dtype, key
            np.testing.assert_array_equal(nxt[:-1], obs[1:], err_msg=key)
        image = "robot0_eye_in_hand_image"
        assert demo[f"next_obs/{image}"].is_virtual
        np.testing.assert_array_equal(demo[f"next_obs/{image}"][n - 1], demo[f"final_obs/{image}"][0])
        assert not np.array_equal(demo[f"next_obs/{image}"][n - 1], demo[f"obs/{image}"][n - 1])
        # the last next observation is what the last action led to: replay that step
        from isp.sim.env import make_env_from_args

        env = make_env_from_args(f["data"].attrs["env_args"])
        try:
            env.reset_to(demo["states"][n - 1])
            frame, _, _, info = env.step_env(demo["actions"][n - 1])
            assert info["success"]
            np.testing.assert_allclose(frame["eef_pos"], demo["next_obs/robot0_eef_pos"][n - 1], atol=1e-3)
        finally:
            env.close()


def test_data_pipeline_reads_the_file(lift_file):
    from isp.data import build_datasets
    from isp.data.config import DataConfig

    train, val, normalizer = build_datasets(DataConfig(path=str(lift_file), val_fraction=0.5))
    sample = train[0]
    assert sample["obs"]["image"].shape[-3:] == (3, 84, 84)
    assert sample["action"].shape[-1] == 10
    assert len(train) > 0 and len(val) > 0


def test_states_replay_to_the_recorded_observations(lift_file):
    from isp.sim.env import make_env_from_args

    with h5py.File(lift_file, "r") as f:
        env = make_env_from_args(f["data"].attrs["env_args"])
        try:
            demo = f["data/demo_1"]
            # robosuite reads observations before the last physics sub-step integrates (2 ms earlier
            # than the state), so a moving arm differs by a fraction of a millimetre
            for t, atol in ((0, 1e-9), (10, 1e-3)):
                frame = env.reset_to(demo["states"][t])
                np.testing.assert_allclose(frame["eef_pos"], demo["obs/robot0_eef_pos"][t], atol=atol)
                np.testing.assert_allclose(frame["eef_quat"], demo["obs/robot0_eef_quat"][t], atol=max(atol, 1e-6))
        finally:
            env.close()


def test_resume_neither_loses_nor_duplicates(tmp_path, monkeypatch, lift_file):
    path = tmp_path / "resume.hdf5"
    real_write = gen.write_demo

    def interrupted(data, name, episode):
        if name == "demo_1":  # die half-way through writing the second demo
            data.create_group(name).create_dataset("actions", data=episode.actions)
            raise KeyboardInterrupt
        real_write(data, name, episode)

    monkeypatch.setattr(gen, "write_demo", interrupted)
    with pytest.raises(KeyboardInterrupt):
        generate("lift", 3, path, workers=1, progress=False)
    monkeypatch.setattr(gen, "write_demo", real_write)
    assert seeds_of(path) == [0]
    with h5py.File(path, "r") as f:
        assert "num_samples" not in f["data/demo_1"].attrs  # the half-written demo is still there
    summary = generate("lift", 3, path, workers=1, progress=False)
    assert summary.new_demos == 2 and summary.demos == 3
    assert seeds_of(path) == [0, 1, 2]
    with h5py.File(path, "r") as f, h5py.File(lift_file, "r") as ref:
        np.testing.assert_array_equal(f["data/demo_1/actions"][()], ref["data/demo_1/actions"][()])
        assert int(f["data"].attrs["total"]) == sum(int(f["data"][k].attrs["num_samples"]) for k in f["data"])
    # asking again for as many demos does nothing
    assert generate("lift", 3, path, workers=1, progress=False).new_demos == 0


def test_resume_with_other_settings_is_refused(tmp_path, lift_file):
    import shutil

    path = tmp_path / "copy.hdf5"
    shutil.copy(lift_file, path)
    with pytest.raises(DatasetError, match="different settings"):
        generate("lift", 3, path, workers=1, seed=5, progress=False)
    other = tmp_path / "other.hdf5"
    with h5py.File(other, "w") as f:
        f.create_group("data")
    with pytest.raises(DatasetError, match="not written by `isp generate`"):
        generate("lift", 1, other, workers=1, progress=False)


@pytest.mark.slow
def test_cli_generate_in_parallel(tmp_path):
    from isp.cli import main

    path = tmp_path / "cli.hdf5"
    assert (
        main(["generate", "--task", "lift", "--demos", "2", "--out", str(path), "--workers", "2", "--no-progress"]) == 0
    )
    assert seeds_of(path) == [0, 1]


def test_demos_go_on_past_the_first_success(lift_file):
    """The default file records STEPS_AFTER_SUCCESS steps after ``dones`` first turns 1, and the
    task is still solved at the end; with 0 the demo stops at the first success and is a prefix."""
    from isp.sim.env import make_env_from_args
    from isp.sim.rollout import record_expert_episode

    with h5py.File(lift_file, "r") as f:
        demo = f["data/demo_0"]
        dones, n = demo["dones"][()], int(demo.attrs["num_samples"])
        first = int(np.argmax(dones))
        assert dones[first] == 1 and not dones[:first].any() and dones[first:].all()
        assert n == first + 1 + gen.STEPS_AFTER_SUCCESS
        recorded = demo["actions_10d"][()]
        env = make_env_from_args(f["data"].attrs["env_args"])
    try:
        short = record_expert_episode(env, seeds_of(lift_file)[0], steps_after_success=0)
    finally:
        env.close()
    assert short.success and short.num_samples == first + 1 and short.dones[-1] == 1
    np.testing.assert_array_equal(short.actions_10d, recorded[: first + 1])
