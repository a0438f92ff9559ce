"""Coffee D2: MimicGen's initial distribution, the lid's hinge, the pod holder, the success check, the expert."""

import numpy as np
import pytest
from expert_run import assert_generated_demo_replays, run_expert_in_small_steps

from isp.sim.env import make_env
from isp.sim.experts.base import quat_wxyz_to_matrix, yaw_of
from isp.sim.tasks import TASKS
from isp.sim.tasks.coffee_d2 import HOLDER_FLOOR_HALF, HOLDER_FLOOR_Z, POD_HALF_HEIGHT


@pytest.fixture(scope="module")
def env():
    env = make_env("coffee_d2", render=False)
    yield env
    env.close()


def _yaw(quat_wxyz: np.ndarray) -> float:
    return yaw_of(quat_wxyz_to_matrix(np.asarray(quat_wxyz)))


def _put_pod(env, pos: np.ndarray) -> None:
    """The pod upright at rest at ``pos`` (its centre)."""
    e = env.robosuite_env
    e.sim.data.set_joint_qpos(e.coffee_pod.joints[0], np.concatenate([pos, [1.0, 0.0, 0.0, 0.0]]))
    e.sim.data.set_joint_qvel(e.coffee_pod.joints[0], np.zeros(6))
    e.sim.forward()


def _set_hinge(env, angle: float) -> None:
    e = env.robosuite_env
    e.sim.data.qpos[e.hinge_qpos_addr] = angle
    e.sim.data.qvel[e.sim.model.jnt_dofadr[e.sim.model.joint_name2id(e.coffee_machine.hinge_joint)]] = 0.0
    e.sim.forward()


def _in_holder(env) -> np.ndarray:
    """(3,) the pod's centre when it stands on the holder's floor."""
    holder = np.array(env.robosuite_env.sim.data.body_xpos[env.robosuite_env.holder_body_id])
    return holder + [0.0, 0.0, HOLDER_FLOOR_Z + HOLDER_FLOOR_HALF + POD_HALF_HEIGHT]


def test_registered_as_tier_two_with_mimicgen_horizon():
    spec = TASKS["coffee_d2"]
    assert (spec.env_name, spec.horizon, spec.tier, spec.module) == ("Coffee_D2", 400, 2, "isp.sim.tasks.coffee_d2")


def test_initial_state_distribution_is_mimicgens(env):
    e = env.robosuite_env
    machines, pods = [], []
    for seed in range(8):
        env.reset(seed=seed)
        data = e.sim.data
        machine, pod = e.position("coffee_machine"), e.position("coffee_pod")
        yaw = _yaw(data.body_xquat[e.machine_body_id]) % (2 * np.pi)
        assert -0.05 <= machine[0] <= 0.05 and 0.1 <= machine[1] <= 0.2, machine
        assert 2 * np.pi / 3 - 1e-9 <= yaw <= 7 * np.pi / 6 + 1e-9, yaw
        assert machine[2] == pytest.approx(0.8 + 0.1105)  # standing on the table
        assert -0.2 <= pod[0] <= 0.05 and -0.3 <= pod[1] <= -0.17, pod
        assert pod[2] == pytest.approx(0.8 + POD_HALF_HEIGHT) and _yaw(data.body_xquat[e.pod_body_id]) == pytest.approx(
            0.0
        )
        assert e.hinge_angle == pytest.approx(2 * np.pi / 3)
        assert not env.is_success()
        machines.append([*machine[:2], yaw])
        pods.append(pod[:2])
    assert np.ptp(np.array(machines), axis=0).min() > 0.03 and np.ptp(np.array(pods), axis=0).min() > 0.03
    assert env.task_state() == {}  # both objects are free bodies: the MuJoCo state holds the episode


def test_lid_hinge_has_mimicgens_range_and_falls_shut_past_vertical(env):
    e = env.robosuite_env
    model = e.sim.model
    joint = model.joint_name2id(e.coffee_machine.hinge_joint)
    np.testing.assert_allclose(model.jnt_range[joint], (0.0, 2 * np.pi / 3))
    assert model.dof_damping[model.jnt_dofadr[joint]] == pytest.approx(0.005)
    env.reset(seed=0)
    for _ in range(200):  # open, it rests against its limit, leaning back over the machine
        e.sim.step()
    assert e.hinge_angle == pytest.approx(2 * np.pi / 3, abs=0.01)
    _set_hinge(env, 1.4)  # a little past vertical: gravity shuts it
    for _ in range(300):
        e.sim.step()
    assert abs(e.hinge_angle) < 0.02 and e.lid_closed()


def test_pod_drops_into_the_holder(env):
    env.reset(seed=1)
    _put_pod(env, _in_holder(env) + [0.002, -0.002, 0.03])
    e = env.robosuite_env
    for _ in range(300):
        e.sim.step()
    np.testing.assert_allclose(e.position("coffee_pod"), _in_holder(env), atol=0.004)
    assert e.pod_in_holder()


def test_success_needs_the_pod_in_the_holder_and_the_lid_closed(env):
    e = env.robosuite_env
    env.reset(seed=2)
    _set_hinge(env, 0.0)
    _put_pod(env, _in_holder(env))
    assert env.is_success() and e.reward() == 1.0
    _put_pod(env, _in_holder(env) + [0.006, 0.0, 0.0])  # off-centre by less than the radii's difference
    assert env.is_success()
    # near misses: the lid at 20 degrees; the pod off-centre by 8 mm; the pod 1 cm too high; on the table
    _put_pod(env, _in_holder(env))
    _set_hinge(env, np.radians(20.0))
    assert e.pod_in_holder() and not env.is_success() and e.reward() == 0.0
    _set_hinge(env, np.radians(10.0))
    assert env.is_success()
    _set_hinge(env, 0.0)
    _put_pod(env, _in_holder(env) + [0.0, 0.008, 0.0])
    assert not env.is_success()
    _put_pod(env, _in_holder(env) + [0.0, 0.0, 0.01])  # its top above the closed lid's bottom face
    assert not env.is_success()
    env.reset(seed=2)
    _set_hinge(env, 0.0)
    assert e.lid_closed() and not env.is_success()


def test_object_observations(env):
    frame = env.reset(seed=5)
    obs = env.last_obs
    e = env.robosuite_env
    np.testing.assert_allclose(obs["coffee_pod_pos"], e.position("coffee_pod"))
    np.testing.assert_allclose(obs["coffee_pod_holder_pos"], e.sim.data.body_xpos[e.holder_body_id])
    assert float(obs["hinge_angle"]) == pytest.approx(2 * np.pi / 3)
    np.testing.assert_allclose(obs["gripper_to_coffee_pod_pos"], obs["coffee_pod_pos"] - frame["eef_pos"], atol=1e-9)
    assert obs["coffee_machine_lid_pos"][2] > obs["coffee_pod_holder_pos"][2]


def test_holding_still_never_succeeds(env):
    from isp.sim.agents import HoldAgent
    from isp.sim.evaluate import evaluate

    result = evaluate(HoldAgent, "coffee_d2", [0], workers=1, env_kwargs={"horizon": 60}, progress=False)
    assert result.success_rate == 0.0 and result.episodes[0].steps == 60


@pytest.mark.parametrize("seed", [0, 3])
def test_expert_inserts_the_pod_and_closes_the_lid_in_small_steps(env, seed):
    info = run_expert_in_small_steps(env, seed)
    assert info["success"] and env.robosuite_env.pod_in_holder()


@pytest.mark.slow
def test_generated_demo_passes_the_checks_and_replays_to_success(tmp_path):
    assert_generated_demo_replays("coffee_d2", tmp_path)
