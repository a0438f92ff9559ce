import json

import h5py
import numpy as np
import pytest

from isp.errors import DatasetError
from isp.geometry.rotations import matrix_to_rotvec, rot6d_to_matrix
from isp.sim.convert import convert_to_absolute
from isp.sim.env import make_env
from isp.sim.experts import make_expert

OUTPUT_MAX = np.array([0.05, 0.05, 0.05, 0.5, 0.5, 0.5])


def record_delta_demo(seed):
    """Drive the lift expert through a DELTA controller: each step asks for the expert's target
    relative to the current grip-site pose (robosuite's delta convention, clipped to [-1, 1])."""
    env = make_env("lift", image_size=32)
    expert = make_expert(env)
    env.reset(seed=seed)
    arm = env.arm_controller  # robosuite builds new controllers at every reset
    arm.input_type, arm.input_ref_frame = "delta", "base"
    expert.reset()
    rows = {"states": [], "actions": [], "eef_pos": [], "eef_quat": [], "goals": []}
    success = False
    for _ in range(120):
        target = expert.act()
        pos, rot = env.eef_pose()
        dpos = (target[:3] - pos) / OUTPUT_MAX[:3]
        drot = matrix_to_rotvec(rot6d_to_matrix(target[3:9]) @ rot.T) / OUTPUT_MAX[3:]
        delta = np.concatenate([np.clip(dpos, -1, 1), np.clip(drot, -1, 1), target[9:]])
        rows["states"].append(env.get_state())
        rows["eef_pos"].append(env.last_obs["robot0_eef_pos"])
        rows["eef_quat"].append(env.last_obs["robot0_eef_quat"])  # hand body, as MimicGen files have
        rows["actions"].append(delta)
        _, _, done, info = env.step_env(delta)
        rows["goals"].append(arm.origin_pos + arm.origin_ori @ arm.goal_pos)
        success = info["success"]
        if done:
            break
    env_args = env.env_args()
    env_args["env_kwargs"]["controller_configs"]["body_parts"]["right"].update(
        input_type="delta", input_ref_frame="base"
    )
    env.close()
    assert success
    return env_args, {k: np.asarray(v) for k, v in rows.items()}


@pytest.fixture(scope="module")
def delta_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("convert") / "delta.hdf5"
    env_args, rows = record_delta_demo(seed=4)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps(env_args)
        demo = data.create_group("demo_0")
        demo.attrs["num_samples"] = len(rows["actions"])
        demo.create_dataset("actions", data=rows["actions"])
        demo.create_dataset("states", data=rows["states"])
        demo.create_dataset("obs/robot0_eef_pos", data=rows["eef_pos"])
        demo.create_dataset("obs/robot0_eef_quat", data=rows["eef_quat"])
        f.create_dataset("mask/train", data=np.array([b"demo_0"]))
    return path, rows


def test_converted_actions_are_the_delta_controllers_goals(delta_file, tmp_path):
    src, rows = delta_file
    dst = tmp_path / "abs.hdf5"
    summary = convert_to_absolute(src, dst, progress=False)
    assert summary.demos == 1 and summary.steps == len(rows["actions"])
    with h5py.File(dst, "r") as f:
        arm = json.loads(f["data"].attrs["env_args"])["env_kwargs"]["controller_configs"]["body_parts"]["right"]
        assert arm["input_type"] == "absolute" and arm["input_ref_frame"] == "world"
        demo = f["data/demo_0"]
        np.testing.assert_allclose(demo["actions_10d"][:, :3], rows["goals"], atol=1e-9)
        np.testing.assert_array_equal(demo["states"][()], rows["states"])
        assert list(f["mask/train"][()]) == [b"demo_0"]
        np.testing.assert_array_equal(demo["obs/robot0_eef_quat_hand"][()], rows["eef_quat"])
        # the new robot0_eef_quat is the grip-site (controller) frame, as SimEnv frames are
        env = make_env("lift", render=False)
        try:
            frame = env.reset_to(rows["states"][0])
            np.testing.assert_allclose(np.abs(demo["obs/robot0_eef_quat"][0] @ frame["eef_quat"]), 1.0, atol=1e-6)
        finally:
            env.close()
    from isp.data.actions import controller_mode

    with h5py.File(dst, "r") as f:
        assert controller_mode(json.loads(f["data"].attrs["env_args"])) == "absolute"


def test_converted_actions_replay_to_success(delta_file, tmp_path):
    src, rows = delta_file
    dst = tmp_path / "abs.hdf5"
    convert_to_absolute(src, dst, progress=False)
    with h5py.File(dst, "r") as f:
        actions = f["data/demo_0/actions_10d"][()]
        actions7 = f["data/demo_0/actions"][()]
        env_args = f["data"].attrs["env_args"]
    np.testing.assert_allclose(actions7[:, :3], actions[:, :3])
    from isp.sim.env import make_env_from_args

    env = make_env_from_args(env_args, render=False)  # the converted file names its environment
    try:
        env.reset(seed=4)
        np.testing.assert_allclose(env.get_state(), rows["states"][0])
        for t, action in enumerate(actions):
            _, _, done, info = env.step(action)
            if t + 1 < len(actions):  # same goals -> same torques -> the same trajectory
                np.testing.assert_allclose(env.get_state()[1:], rows["states"][t + 1][1:], atol=1e-6)
        assert info["success"]
    finally:
        env.close()


def test_bad_inputs(tmp_path, delta_file):
    from isp.cli import main

    src, _ = delta_file
    with pytest.raises(DatasetError, match="must be a new file"):
        convert_to_absolute(src, src)
    absolute = tmp_path / "abs.hdf5"
    convert_to_absolute(src, absolute, progress=False)
    with pytest.raises(DatasetError, match="already takes absolute poses"):
        convert_to_absolute(absolute, tmp_path / "again.hdf5", progress=False)
    broken = tmp_path / "broken.hdf5"
    with h5py.File(src, "r") as fin, h5py.File(broken, "w") as f:
        fin.copy(fin["data"], f, name="data")
        del f["data/demo_0/states"]
        f["data/demo_0/states"] = np.zeros((3, 5))
    with pytest.raises(DatasetError, match=r"demo_0/states: expected shape"):
        convert_to_absolute(broken, tmp_path / "out.hdf5", progress=False)
    assert not (tmp_path / "out.hdf5").exists()
    assert main(["convert-delta", str(broken), str(tmp_path / "out.hdf5"), "--no-progress"]) == 2


def test_mimicgen_style_file_with_a_different_model(delta_file, tmp_path):
    """A robosuite-1.4 file as MimicGen ships it: flat OSC_POSE controller with control_delta, no
    'isp' entry, and states of a model with more objects than ours (extra qpos/qvel columns)."""
    src, rows = delta_file
    with h5py.File(src, "r") as f:
        demo = f["data/demo_0"]
        actions, states = demo["actions"][()], demo["states"][()]
        eef_pos, eef_quat = demo["obs/robot0_eef_pos"][()], demo["obs/robot0_eef_quat"][()]
    nq = make_env("lift", render=False).robosuite_env.sim.model.nq
    extra = np.full((len(states), 7), 0.3)  # another free-jointed object's qpos, inserted after ours
    foreign_states = np.concatenate([states[:, : 1 + nq], extra, states[:, 1 + nq :], extra[:, :6]], 1)
    env_args = {
        "env_name": "Lift",
        "type": 1,
        "env_version": "1.4.1",
        "env_kwargs": {
            "robots": ["Panda"],
            "controller_configs": {
                "type": "OSC_POSE",
                "input_max": 1,
                "input_min": -1,
                "output_max": OUTPUT_MAX.tolist(),
                "output_min": (-OUTPUT_MAX).tolist(),
                "kp": 150,
                "control_delta": True,
                "uncouple_pos_ori": True,
            },
        },
    }
    path = tmp_path / "mimicgen_like.hdf5"
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps(env_args)
        demo = data.create_group("demo_7")
        demo.attrs["num_samples"] = len(actions)
        demo.attrs["model_file"] = "<mujoco/>"  # MimicGen keeps each demo's model XML: copied, not used
        demo.create_dataset("actions", data=actions)
        demo.create_dataset("states", data=foreign_states)
        demo.create_dataset("obs/robot0_eef_pos", data=eef_pos)
        demo.create_dataset("obs/robot0_eef_quat", data=eef_quat)
    out = tmp_path / "abs.hdf5"
    convert_to_absolute(path, out, progress=False)
    with h5py.File(out, "r") as f:
        demo = f["data/demo_7"]
        np.testing.assert_allclose(demo["actions_10d"][:, :3], rows["goals"], atol=1e-9)
        np.testing.assert_array_equal(demo["states"][()], foreign_states)
        assert demo.attrs["model_file"] == "<mujoco/>"
        converted = json.loads(f["data"].attrs["env_args"])
        assert converted["env_kwargs"]["controller_configs"]["control_delta"] is False
