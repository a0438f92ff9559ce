import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from isp.errors import ConfigError
from isp.sim.env import CAMERA, from_env_action, make_env, to_env_action
from isp.sim.tasks import TASKS

FIRST_TIER = ["lift", "stack_d1", "stack_three_d1", "square_d2", "nut_assembly_d0", "pick_place_d0"]


def test_first_tier_tasks_registered():
    assert set(FIRST_TIER) <= set(TASKS)
    assert {t: TASKS[t].horizon for t in FIRST_TIER} == {
        "lift": 400,
        "stack_d1": 400,
        "stack_three_d1": 400,
        "square_d2": 400,
        "nut_assembly_d0": 500,
        "pick_place_d0": 1000,
    }


def test_unknown_task_is_a_config_error():
    with pytest.raises(ConfigError, match="unknown task 'stak'"):
        make_env("stak")


@pytest.mark.parametrize("task", list(TASKS))
def test_task_builds_renders_at_fovy_130_and_resets_from_seed(task):
    env = make_env(task, image_size=32)
    try:
        model = env.robosuite_env.sim.model
        cam = model.camera_name2id(CAMERA)
        assert model.cam_fovy[cam] == pytest.approx(130.0)
        np.testing.assert_allclose(model.cam_pos[cam], (0.09, 0.0, 0.03))
        assert model.body_id2name(model.cam_bodyid[cam]) == "robot0_right_hand"
        a = env.reset(seed=7)
        state_a, task_a = env.get_state(), env.task_state()
        assert a["image"].shape == (32, 32, 3) and a["image"].dtype == np.uint8
        assert a["image"].std() > 5  # something was rendered
        assert a["eef_pos"].shape == (3,) and a["eef_quat"].shape == (4,) and a["gripper_qpos"].shape == (2,)
        frame, reward, done, info = env.step(env.current_action())
        assert not done and not info["success"] and reward == 0.0
        b = env.reset(seed=8)
        assert not np.array_equal(env.get_state()[1:], state_a[1:])
        c = env.reset(seed=7)
        np.testing.assert_array_equal(env.get_state(), state_a)
        np.testing.assert_array_equal(c["image"], a["image"])
        for key, value in task_a.items():
            np.testing.assert_array_equal(env.task_state()[key], value)
        assert not np.array_equal(b["image"], a["image"])
    finally:
        env.close()


def test_image_is_upright_and_eef_quat_is_the_controller_frame():
    env = make_env("lift", image_size=64)
    try:
        frame = env.reset(seed=0)
        # the gripper fingers are in the lower part of the upright eye-in-hand image (dark pixels)
        image = frame["image"].astype(float).mean(-1)
        assert image[48:].min() < image[:16].min()
        _, rot = env.eef_pose()
        q = frame["eef_quat"]
        np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), rot, atol=1e-5)
        controller = env.arm_controller
        target = env.current_action()
        env.step(target)
        np.testing.assert_allclose(controller.goal_pos, target[:3], atol=1e-9)
    finally:
        env.close()


def test_action_conversion_matches_scipy():
    rng = np.random.default_rng(0)
    rotvec = Rotation.random(50, random_state=1).as_rotvec()
    a7 = np.concatenate([rng.normal(size=(50, 3)), rotvec, rng.uniform(-1, 1, size=(50, 1))], 1)
    a10 = from_env_action(a7)
    mats = Rotation.from_rotvec(rotvec).as_matrix()
    np.testing.assert_allclose(a10[:, 3:6], mats[:, :, 0], atol=1e-12)
    np.testing.assert_allclose(a10[:, 6:9], mats[:, :, 1], atol=1e-12)
    back = to_env_action(a10)
    np.testing.assert_allclose(Rotation.from_rotvec(back[:, 3:6]).as_matrix(), mats, atol=1e-9)
    np.testing.assert_array_equal(back[:, [0, 1, 2, 6]], a7[:, [0, 1, 2, 6]])
    with pytest.raises(ValueError, match="last dimension 10"):
        to_env_action(a7)


def test_reset_to_restores_model_level_task_state():
    env = make_env("square_d2", render=False)
    try:
        env.reset(seed=3)
        state, task = env.get_state(), env.task_state()
        assert set(task) == {"peg_pose"}
        env.reset(seed=4)
        assert not np.allclose(env.task_state()["peg_pose"], task["peg_pose"])
        env.reset_to(state, task)
        np.testing.assert_array_equal(env.task_state()["peg_pose"], task["peg_pose"])
        np.testing.assert_array_equal(env.get_state(), state)
        with pytest.raises(ConfigError, match="exactly 'peg_pose'"):
            env.reset_to(state, {"bogus": np.zeros(1)})
    finally:
        env.close()
    lift = make_env("lift", render=False)
    try:
        lift.reset(seed=0)
        with pytest.raises(ConfigError, match="no model-level task state"):
            lift.reset_to(lift.get_state(), {"peg_pose": np.zeros(4)})
    finally:
        lift.close()
