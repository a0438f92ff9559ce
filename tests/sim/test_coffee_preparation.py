"""CoffeePreparation D1: MimicGen's initial distribution, the pod in the long drawer, the success check, the expert."""

import numpy as np
import pytest
from expert_run import assert_generated_demo_replays, run_expert_in_small_steps

from isp.errors import ConfigError
from isp.sim.env import make_env
from isp.sim.experts.base import quat_wxyz_to_matrix, yaw_of
from isp.sim.tasks import TASKS
from isp.sim.tasks.cabinet import LongCabinetObject
from isp.sim.tasks.coffee_d2 import HOLDER_FLOOR_HALF, HOLDER_FLOOR_Z, POD_HALF_HEIGHT
from isp.sim.tasks.coffee_preparation_d1 import BASE_FRONT
from isp.sim.tasks.mug_cleanup_d1 import MUG_HALF_HEIGHT

PLATE_TOP = -0.1055 + 0.005  # the base plate's top face, machine frame
PLATE_FRONT = 0.1505 + BASE_FRONT


@pytest.fixture(scope="module")
def env():
    env = make_env("coffee_preparation_d1", render=False)
    yield env
    env.close()


def _yaw(quat_wxyz: np.ndarray) -> float:
    return yaw_of(quat_wxyz_to_matrix(np.asarray(quat_wxyz)))


def _machine_point(env, local) -> np.ndarray:
    e = env.robosuite_env
    rot = np.array(e.sim.data.body_xmat[e.machine_body_id]).reshape(3, 3)
    return np.array(e.sim.data.body_xpos[e.machine_body_id]) + rot @ np.asarray(local, dtype=np.float64)


def _put(env, joint: str, pos: np.ndarray, quat_wxyz) -> None:
    e = env.robosuite_env
    e.sim.data.set_joint_qpos(joint, np.concatenate([pos, quat_wxyz]))
    e.sim.data.set_joint_qvel(joint, np.zeros(6))
    e.sim.forward()


def _set_hinge(env, angle: float) -> None:
    e = env.robosuite_env
    e.set_hinge(angle)
    e.sim.data.qvel[e.sim.model.jnt_dofadr[e.sim.model.joint_name2id(e.coffee_machine.hinge_joint)]] = 0.0
    e.sim.forward()


def _mug_on_plate(env, y: float = 0.19, tilt: float = 0.0) -> None:
    """The mug at machine-frame y on the base plate (0.5 mm into it: in contact), turned with the
    machine and tilted by ``tilt`` about the world x axis."""
    e = env.robosuite_env
    yaw = _yaw(e.sim.data.body_xquat[e.machine_body_id])
    cy, sy, cx, sx = np.cos(yaw / 2), np.sin(yaw / 2), np.cos(tilt / 2), np.sin(tilt / 2)
    quat = [cx * cy, sx * cy, -sx * sy, cx * sy]  # Rx(tilt) Rz(yaw), wxyz
    _put(env, e.mug.joints[0], _machine_point(env, (0.0, y, PLATE_TOP + MUG_HALF_HEIGHT - 0.0005)), quat)


def _pod_in_holder(env, lift: float = 0.0) -> None:
    e = env.robosuite_env
    holder = np.array(e.sim.data.body_xpos[e.holder_body_id])
    _put(
        env,
        e.coffee_pod.joints[0],
        holder + [0.0, 0.0, HOLDER_FLOOR_Z + HOLDER_FLOOR_HALF + POD_HALF_HEIGHT + lift],
        [1.0, 0, 0, 0],
    )


def test_registered_as_tier_two_with_mimicgen_horizon():
    spec = TASKS["coffee_preparation_d1"]
    assert (spec.env_name, spec.horizon, spec.tier, spec.module) == (
        "CoffeePreparation_D1",
        800,
        2,
        "isp.sim.tasks.coffee_preparation_d1",
    )


def test_initial_state_distribution_is_mimicgens(env):
    e = env.robosuite_env
    assert isinstance(e.cabinet, LongCabinetObject)
    machines, mugs, pods = [], [], []
    for seed in range(8):
        env.reset(seed=seed)
        data = e.sim.data
        np.testing.assert_allclose(env.task_state()["cabinet_pose"], (0.15, -0.35, 0.805, np.pi))
        machine, mug, pod = e.position("coffee_machine"), e.position("mug"), e.position("coffee_pod")
        yaw = _yaw(data.body_xquat[e.machine_body_id])
        assert -0.25 <= machine[0] <= -0.15 and -0.30 <= machine[1] <= -0.25, machine
        assert abs(yaw) <= np.pi / 6 + 1e-9 and machine[2] == pytest.approx(0.8 + 0.1105)
        assert -0.15 <= mug[0] <= 0.20 and 0.05 <= mug[1] <= 0.25, mug
        assert mug[2] == pytest.approx(0.8 + MUG_HALF_HEIGHT) and e.mug_upright()
        # the pod: in the plate's frame (turned by pi with the cabinet) in MimicGen's box, 1 mm above it
        plate = np.array(data.geom_xpos[e.drawer_bottom_geom_id])
        local = -(pod[:2] - plate[:2])
        assert -0.03 <= local[0] <= 0.03 and -0.05 <= local[1] <= 0.03, local
        assert pod[2] == pytest.approx(plate[2] + 0.008 + POD_HALF_HEIGHT + 0.001)
        assert e.hinge_angle == 0.0 and e.drawer_qpos == 0.0 and not env.is_success()
        machines.append([*machine[:2], yaw])
        mugs.append([*mug[:2], _yaw(data.body_xquat[e.mug_body_id])])
        pods.append(local)
    assert np.ptp(np.array(machines), axis=0).min() > 0.02 and np.ptp(np.array(mugs), axis=0).min() > 0.1
    assert np.ptp(np.array(pods), axis=0).min() > 0.02


def test_reset_to_restores_the_cabinet_pose(env):
    env.reset(seed=3)
    state, task = env.get_state(), env.task_state()
    env.reset(seed=4)
    env.reset_to(state, task)
    np.testing.assert_array_equal(env.task_state()["cabinet_pose"], task["cabinet_pose"])
    np.testing.assert_array_equal(env.get_state(), state)
    with pytest.raises(ConfigError, match="CoffeePreparation_D1 task state needs exactly 'cabinet_pose'"):
        env.reset_to(state, {"peg_pose": np.zeros(4)})


def test_long_drawer_stops_with_the_pod_out_from_under_the_roof(env):
    e = env.robosuite_env
    env.reset(seed=0)
    model = e.sim.model
    joint = model.joint_name2id(e.cabinet.joints[0])
    np.testing.assert_allclose(model.jnt_range[joint], (-1.0, 0.0))
    assert model.dof_damping[model.jnt_dofadr[joint]] == pytest.approx(100.0)
    e.sim.data.qpos[e.drawer_qpos_addr] = -0.15
    e.sim.data.qvel[model.jnt_dofadr[joint]] = -1.0  # flung out: about 0.08 m further without the stop
    e.sim.forward()
    for _ in range(200):
        e.sim.step()
    assert -0.205 < e.drawer_qpos < -0.19  # the back wall caught on the front posts
    plate = np.array(e.sim.data.geom_xpos[e.drawer_bottom_geom_id])
    roof_front = -0.35 + 0.155  # world y of the roof's front edge (the cabinet is turned by pi)
    # the pod's whole range (its axis at most 0.03 m inward of the plate's centre), and a hand around it, is out
    assert plate[1] - 0.03 - 0.032 > roof_front


def test_success_needs_the_mug_on_the_base_the_pod_in_the_holder_and_the_lid_closed(env):
    e = env.robosuite_env
    env.reset(seed=2)
    _pod_in_holder(env)
    _mug_on_plate(env)
    _set_hinge(env, 0.0)
    assert e.pod_in_holder() and e.mug_on_machine() and e.lid_closed()
    assert env.is_success() and e.reward() == 1.0
    _mug_on_plate(env, y=PLATE_FRONT - 0.03)  # near the plate's front edge, still on it
    assert env.is_success()
    # near misses: the lid at 20 degrees; the pod 1 cm too high; the mug tilted; the mug on the table
    _mug_on_plate(env)
    _set_hinge(env, np.radians(20.0))
    assert not env.is_success() and e.reward() == 0.0
    _set_hinge(env, 0.0)
    _pod_in_holder(env, lift=0.01)
    assert not env.is_success()
    _pod_in_holder(env)
    _mug_on_plate(env, tilt=0.1)
    assert not e.mug_upright() and not env.is_success()
    _mug_on_plate(env, y=PLATE_FRONT + 0.05)  # in front of the plate, standing on the table
    assert e.mug_upright() and not e.mug_on_machine() and not env.is_success()
    env.reset(seed=2)  # the initial lid is closed, but nothing is in place
    assert e.lid_closed() and not env.is_success()


def test_object_observations(env):
    frame = env.reset(seed=5)
    obs = env.last_obs
    e = env.robosuite_env
    np.testing.assert_allclose(obs["mug_pos"], e.position("mug"))
    np.testing.assert_allclose(obs["coffee_pod_pos"], e.position("coffee_pod"))
    np.testing.assert_allclose(obs["cabinet_pos"], e.cabinet_pose[:3])
    np.testing.assert_allclose(obs["gripper_to_mug_pos"], obs["mug_pos"] - frame["eef_pos"], atol=1e-9)
    np.testing.assert_allclose(obs["gripper_to_coffee_pod_pos"], obs["coffee_pod_pos"] - frame["eef_pos"], atol=1e-9)
    assert float(obs["hinge_angle"]) == 0.0 and float(obs["drawer_joint_pos"]) == 0.0


def test_holding_still_never_succeeds():
    from isp.sim.agents import HoldAgent
    from isp.sim.evaluate import evaluate

    result = evaluate(HoldAgent, "coffee_preparation_d1", [0], workers=1, env_kwargs={"horizon": 60}, progress=False)
    assert result.success_rate == 0.0 and result.episodes[0].steps == 60


@pytest.mark.parametrize("seed", [0, 3])
def test_expert_does_every_stage_in_small_steps(env, seed):
    e = env.robosuite_env
    seen = set()

    def stages() -> None:
        seen.update(
            name
            for name, done in (
                ("lid open", e.hinge_angle > np.radians(100)),
                ("drawer open", e.drawer_qpos < -0.16),
                ("pod grasped", e.grasped(e.coffee_pod)),
            )
            if done
        )

    info = run_expert_in_small_steps(env, seed, stages)
    assert info["success"] and seen == {"lid open", "drawer open", "pod grasped"}
    assert e.mug_on_machine() and e.pod_in_holder() and e.lid_closed()


@pytest.mark.slow
def test_generated_demo_passes_the_checks_and_replays_to_success(tmp_path):
    assert_generated_demo_replays("coffee_preparation_d1", tmp_path)
