"""Kitchen D1: MimicGen's initial distribution, the switch, the latched success check, the expert."""

import numpy as np
import pytest
from expert_run import assert_generated_demo_replays, run_expert_in_small_steps

from isp.errors import ConfigError
from isp.sim.env import CAMERA, make_env
from isp.sim.experts.base import quat_wxyz_to_matrix, yaw_of
from isp.sim.tasks import TASKS
from isp.sim.tasks.kitchen_d1 import BURNER_HALF, BURNER_Z, POT_BOTTOM, POT_WALL_TOP

TABLE = np.array((-0.2, 0.0, 0.9))


@pytest.fixture(scope="module")
def env():
    env = make_env("kitchen_d1", render=False)
    yield env
    env.close()


def _yaw(quat_wxyz) -> float:
    return yaw_of(quat_wxyz_to_matrix(np.asarray(quat_wxyz)))


def _put(env, joint: str, pos, quat_wxyz=(1.0, 0.0, 0.0, 0.0)) -> None:
    e = env.robosuite_env
    e.sim.data.set_joint_qpos(joint, np.concatenate([np.asarray(pos, dtype=np.float64), quat_wxyz]))
    e.sim.data.set_joint_qvel(joint, np.zeros(6))
    e.sim.forward()


def _set_switch(env, angle: float) -> None:
    e = env.robosuite_env
    e.sim.data.qpos[e.switch_qpos_addr] = angle
    e.sim.data.qvel[e.switch_dof] = 0.0
    e.sim.forward()


def _pot_on(env, xy, floor_z: float) -> np.ndarray:
    """The pot upright with its bottom 0.2 mm into a surface at ``floor_z`` (in contact); the bread in it."""
    e = env.robosuite_env
    pot = np.array([xy[0], xy[1], floor_z - POT_BOTTOM - 0.0002])
    _put(env, e.pot.joints[0], pot)
    _put(env, e.bread.joints[0], pot + [0.0, 0.0, 0.0075 + 0.02 - 0.0002])
    return pot


def test_registered_as_tier_two_with_mimicgen_horizon():
    spec = TASKS["kitchen_d1"]
    assert (spec.env_name, spec.horizon, spec.tier, spec.module) == ("Kitchen_D1", 800, 2, "isp.sim.tasks.kitchen_d1")


def test_initial_state_distribution_is_mimicgens(env):
    e = env.robosuite_env
    rows = []
    for seed in range(8):
        env.reset(seed=seed)
        task = env.task_state()
        stove, button, serving = task["stove_pose"], task["button_pose"], task["serving_region_pose"]
        assert (
            0.06 <= stove[0] - TABLE[0] <= 0.23 and 0.095 <= stove[1] <= 0.25 and stove[2] == 0.895 and stove[3] == 0.0
        )
        assert -0.2 <= button[0] - TABLE[0] <= 0.06 and 0.05 <= button[1] <= 0.2 and button[2] == 0.895
        assert button[3] == pytest.approx(np.pi)
        assert serving[0] - TABLE[0] == pytest.approx(0.345) and -0.2 <= serving[1] <= -0.05 and serving[2] == 0.878
        bread, pot = e.position("bread"), e.position("pot")
        assert -0.2 <= bread[0] - TABLE[0] <= 0.0 and -0.25 <= bread[1] <= -0.05 and bread[2] == pytest.approx(0.93)
        assert 0.08 <= pot[0] - TABLE[0] <= 0.18 and -0.2 <= pot[1] <= -0.05 and pot[2] == pytest.approx(0.91)
        assert abs(_yaw(e.sim.data.body_xquat[e.pot_body_id])) <= np.pi / 6 + 1e-9
        assert abs(_yaw(e.sim.data.body_xquat[e.bread_body_id])) <= np.pi / 2 + 1e-9
        np.testing.assert_allclose(e.position("stove"), stove[:3])
        assert e.switch_angle == -0.3 and not e.stove_on() and not e.stove_cooked
        assert not bool(task["stove_cooked"]) and not env.is_success()
        rows.append([*stove[:2], *button[:2], serving[1], *bread[:2], *pot[:2]])
    assert np.ptp(np.array(rows), axis=0).min() > 0.02  # actually random


def test_switch_is_a_damped_limited_hinge_and_lights_the_burner():
    env = make_env("kitchen_d1", image_size=32)
    try:
        e = env.robosuite_env
        model = e.sim.model
        joint = model.joint_name2id(e.button.hinge_joint)
        np.testing.assert_allclose(model.jnt_range[joint], (-0.3, 0.3))
        assert model.dof_damping[e.switch_dof] == pytest.approx(0.1)
        assert model.dof_frictionloss[e.switch_dof] == pytest.approx(0.1)
        env.reset(seed=1)
        off = env.last_obs[f"{CAMERA}_image"].copy()
        assert model.site_rgba[e.burner_site_id][3] == 0.0
        # pushed: a torque on the switch body about the hinge's axis turns it to its upper limit, and it stays
        hold = env.current_action()
        axis = np.array(e.sim.data.xmat[model.body_name2id(e.button.switch_body)]).reshape(3, 3)[:, 0]
        body = model.body_name2id(e.button.switch_body)
        for _ in range(10):
            e.sim.data.xfrc_applied[body, 3:] = 1.0 * axis
            env.step(hold)
        e.sim.data.xfrc_applied[body] = 0.0
        for _ in range(10):
            env.step(hold)
        assert 0.25 < e.switch_angle <= 0.31 and e.stove_on()
        assert float(env.last_obs["stove_on"]) == 1.0 and model.site_rgba[e.burner_site_id][3] == 1.0
        # the red burner is in the MuJoCo state's image after a reset_to, and gone again off
        state = env.get_state()
        env.reset(seed=1)
        np.testing.assert_array_equal(env.last_obs[f"{CAMERA}_image"], off)
        env.reset_to(state, env.task_state())
        assert model.site_rgba[e.burner_site_id][3] == 1.0
    finally:
        env.close()


def test_reset_to_restores_the_fixtures_and_the_latch(env):
    e = env.robosuite_env
    env.reset(seed=3)
    state, task = env.get_state(), env.task_state()
    env.reset(seed=4)
    assert not np.allclose(env.task_state()["stove_pose"], task["stove_pose"])
    e._cooked = True
    env.reset_to(state, task)
    for key in ("stove_pose", "button_pose", "serving_region_pose"):
        np.testing.assert_array_equal(env.task_state()[key], task[key])
    assert not e.stove_cooked
    np.testing.assert_array_equal(env.get_state(), state)
    np.testing.assert_allclose(e.position("stove"), task["stove_pose"][:3])
    env.reset_to(state, {**task, "stove_cooked": np.array(True)})
    assert e.stove_cooked
    with pytest.raises(ConfigError, match="Kitchen_D1 task state needs exactly"):
        env.reset_to(state, {"cabinet_pose": np.zeros(4)})
    with pytest.raises(ConfigError, match=r"stove_pose: expected a finite \(4,\)"):
        env.reset_to(state, {**task, "stove_pose": np.zeros(3)})


def test_cooking_latches_only_with_the_stove_on_the_pot_on_the_burner_and_the_bread_in_it(env):
    e = env.robosuite_env
    env.reset(seed=2)
    stove = env.task_state()["stove_pose"]
    burner_top = stove[2] + BURNER_Z + BURNER_HALF[2]
    _pot_on(env, stove[:2], burner_top)
    hold = env.current_action()
    env.step(hold)
    assert e.pot_on_stove() and e.bread_in_pot() and not e.stove_on() and not e.stove_cooked  # off: nothing
    _set_switch(env, 0.3)
    env.step(hold)
    assert e.stove_cooked
    _set_switch(env, -0.3)
    env.step(hold)
    assert e.stove_cooked  # latched
    # on, with the pot on the burner but the bread beside it on the table: no
    env.reset(seed=2)
    _pot_on(env, stove[:2], burner_top)
    _put(env, e.bread.joints[0], [stove[0], stove[1] - 0.2, 0.9 + 0.0198])  # on the table, 2 mm into it
    _set_switch(env, 0.3)
    env.step(env.current_action())
    assert e.stove_on() and e.pot_on_stove() and not e.bread_in_pot() and not e.stove_cooked


def test_success_needs_the_pot_served_the_stove_off_the_bread_in_and_the_latch(env):
    e = env.robosuite_env
    env.reset(seed=5)
    serving = env.task_state()["serving_region_pose"]
    pot = _pot_on(env, serving[:2] + [-0.04, 0.09], 0.9)
    assert e.pot_in_serving_region() and e.bread_in_pot() and not e.stove_on()
    assert not env.is_success()  # never cooked
    e._cooked = True
    assert env.is_success() and e.reward() == 1.0
    _set_switch(env, 0.0)  # on (at the hinge's 0)
    assert e.stove_on() and not env.is_success()
    _set_switch(env, -0.3)
    _put(env, e.bread.joints[0], [pot[0], pot[1] - 0.2, 0.9198])  # the bread out of the pot, on the table
    assert not e.bread_in_pot() and not env.is_success()
    _pot_on(env, serving[:2] + [-0.055, 0.0], 0.9)  # 5.5 cm short of the region's centre
    assert not e.pot_in_serving_region() and not env.is_success()
    pot = _pot_on(env, serving[:2], 0.9)
    _put(env, e.pot.joints[0], pot + [0.0, 0.0, 0.06])  # lifted 6 cm
    assert not e.pot_in_serving_region()


def test_object_observations(env):
    frame = env.reset(seed=6)
    obs, e = env.last_obs, env.robosuite_env
    for name in ("bread", "pot", "stove", "button", "serving_region"):
        np.testing.assert_allclose(obs[f"{name}_pos"], e.position(name))
    np.testing.assert_allclose(obs["gripper_to_pot_pos"], obs["pot_pos"] - frame["eef_pos"], atol=1e-9)
    np.testing.assert_allclose(obs["gripper_to_bread_pos"], obs["bread_pos"] - frame["eef_pos"], atol=1e-9)
    assert float(obs["button_joint_pos"]) == -0.3 and float(obs["stove_on"]) == 0.0


def test_holding_still_never_succeeds():
    from isp.sim.agents import HoldAgent
    from isp.sim.evaluate import evaluate

    result = evaluate(HoldAgent, "kitchen_d1", [0], workers=1, env_kwargs={"horizon": 60}, progress=False)
    assert result.success_rate == 0.0 and result.episodes[0].steps == 60


@pytest.mark.parametrize("seed", [0, pytest.param(4, marks=pytest.mark.slow)])
def test_expert_does_every_stage_in_small_steps(env, seed):
    e = env.robosuite_env
    seen = set()

    def stages() -> None:
        seen.update(
            name
            for name, done in (
                ("stove on", e.stove_on()),
                ("pot grasped", e.grasped(e.pot)),
                ("pot on stove", e.pot_on_stove() and not e.grasped(e.pot)),
                ("bread grasped", e.grasped(e.bread)),
                ("cooked", e.stove_cooked),
            )
            if done
        )

    info = run_expert_in_small_steps(env, seed, stages)
    assert info["success"] and seen == {"stove on", "pot grasped", "pot on stove", "bread grasped", "cooked"}
    pot = e.position("pot")
    assert (
        e.bread_in_pot()
        and not e.stove_on()
        and pot[2] + POT_BOTTOM < 0.91
        and e.position("bread")[2] < pot[2] + POT_WALL_TOP
    )


@pytest.mark.slow
def test_generated_demo_passes_the_checks_and_replays_to_success(tmp_path):
    assert_generated_demo_replays("kitchen_d1", tmp_path)
