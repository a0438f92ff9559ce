import numpy as np
import pytest
from drawer import assert_reset_to_restores_the_cabinet_pose, place_in_drawer
from expert_run import run_expert_in_small_steps

from isp.errors import ConfigError
from isp.sim.env import make_env
from isp.sim.tasks import TASKS


@pytest.fixture(scope="module")
def env():
    env = make_env("hammer_cleanup_d1", render=False)
    yield env
    env.close()


def _put_hammer(env, drawer_q: float, local: tuple[float, float, float]) -> None:
    """Drawer slide at ``drawer_q``, hammer lying at ``local`` (drawer frame) turned with the cabinet; settle."""
    e = env.robosuite_env
    quat = e.sim.data.get_joint_qpos(e.hammer.joints[0])[3:].copy()  # lying as placed at reset
    yaw = e.cabinet_pose[3]
    turn = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    w1, v1, w2, v2 = turn[0], turn[1:], quat[0], quat[1:]
    quat = np.concatenate([[w1 * w2 - v1 @ v2], w1 * v2 + w2 * v1 + np.cross(v1, v2)])
    place_in_drawer(env, e.hammer.joints[0], drawer_q, local, quat, settle_steps=15)


def test_registered_as_tier_two_with_mimicgen_horizon():
    spec = TASKS["hammer_cleanup_d1"]
    assert (spec.env_name, spec.horizon, spec.tier) == ("HammerCleanup_D1", 500, 2)


def test_success_only_with_hammer_in_closed_drawer(env):
    e = env.robosuite_env
    env.reset(seed=0)
    assert not env.is_success() and e.reward() == 0.0
    bottom_top = -0.04 + 0.008  # drawer bottom plate's top face in the drawer frame
    _put_hammer(env, 0.0, (0.0, -0.01, bottom_top + 0.02))
    assert e.hammer_in_drawer() and e.drawer_closed()
    assert env.is_success() and e.reward() == 1.0
    # near miss: hammer inside but the drawer pulled out
    env.reset(seed=0)
    _put_hammer(env, -0.12, (0.0, -0.04, bottom_top + 0.02))
    assert e.hammer_in_drawer() and not e.drawer_closed() and not env.is_success()
    # near miss: drawer (almost) closed with the hammer inside, but 1.5 cm out
    env.reset(seed=0)
    _put_hammer(env, -0.015, (0.0, -0.01, bottom_top + 0.02))
    assert e.hammer_in_drawer() and not env.is_success()
    # near miss: drawer closed, hammer on the cabinet's roof
    env.reset(seed=0)
    _put_hammer(env, 0.0, (0.0, 0.05, 0.129 - 0.076 + 0.02))
    assert e.drawer_closed() and not e.hammer_in_drawer() and not env.is_success()
    # and on the table next to it
    env.reset(seed=0)
    hold = env.current_action()
    for _ in range(15):
        env.step(hold)
    assert e.drawer_closed() and not e.hammer_in_drawer() and not env.is_success()


def test_drawer_slides_within_its_joint_range_up_to_its_stop(env):
    """Pulled out, the drawer slides until its back wall catches on the housing's front posts (as
    MimicGen's drawer: about 0.145 m out); it touches the housing nowhere else; pushed, it closes."""
    e = env.robosuite_env
    sim = e.sim
    env.reset(seed=2)
    joint = sim.model.joint_name2id(e.cabinet.joints[0])
    np.testing.assert_allclose(sim.model.jnt_range[joint], (-1.0, 0.0))
    name = sim.model.geom_id2name
    drawer_geoms = {sim.model.geom_name2id(g) for g in e.cabinet.contact_geoms if "_drawer_" in g}
    housing_geoms = {sim.model.geom_name2id(g) for g in e.cabinet.contact_geoms if "_housing_" in g}
    axis = np.array(sim.data.body_xmat[e.drawer_body_id]).reshape(3, 3)[:, 1]
    force = np.zeros(6)
    trace = []
    for push, steps in ((-30.0, 600), (30.0, 600)):  # pull out (-y of the cabinet), then push back in
        force[:3] = push * axis
        for _ in range(steps):
            sim.data.xfrc_applied[e.drawer_body_id] = force
            sim.step()
            trace.append(e.drawer_qpos)
            for c in sim.data.contact[: sim.data.ncon]:
                pair = {int(c.geom1), int(c.geom2)}
                if pair & drawer_geoms and pair & housing_geoms:
                    names = sorted(name(g) for g in pair)
                    assert names[0] == "CabinetObject_drawer_back" and "_post_" in names[1], names
                    assert e.drawer_qpos < -0.13
    sim.data.xfrc_applied[e.drawer_body_id] = 0.0
    trace = np.array(trace)
    assert -0.16 < trace.min() < -0.13  # out to the stop, not beyond
    assert trace.min() >= -1.0 and trace.max() <= 0.005  # within the joint range (soft limits)
    assert abs(trace[-1]) < 0.002  # and back in, closed


def test_initial_state_distribution_is_mimicgens(env):
    e = env.robosuite_env
    poses, hammers = [], []
    for seed in range(8):
        env.reset(seed=seed)
        poses.append(env.task_state()["cabinet_pose"])
        qpos = e.sim.data.get_joint_qpos(e.hammer.joints[0])
        rot = np.array(e.sim.data.body_xmat[e.hammer_body_id]).reshape(3, 3)
        hammers.append(np.concatenate([qpos[:3], [abs(rot[2, 1])]]))
        assert e.drawer_qpos == 0.0
    poses, hammers = np.array(poses), np.array(hammers)
    table = np.array((-0.2, 0.0, 0.9))
    assert np.all((poses[:, 0] >= table[0] + 0.0) & (poses[:, 0] <= table[0] + 0.2))
    assert np.all((poses[:, 1] >= 0.2) & (poses[:, 1] <= 0.3))
    np.testing.assert_allclose(poses[:, 2], 0.905)
    assert np.all(np.abs(poses[:, 3]) <= np.pi / 6 + 1e-9)
    assert np.all((hammers[:, 0] >= table[0] - 0.2) & (hammers[:, 0] <= table[0] + 0.2))
    assert np.all((hammers[:, 1] >= -0.25) & (hammers[:, 1] <= -0.13))
    np.testing.assert_allclose(hammers[:, 3], 1.0, atol=1e-6)  # lying: the hammer's y axis is vertical
    assert np.ptp(poses[:, 3]) > 0.2 and np.ptp(hammers[:, 0]) > 0.1  # actually random
    assert 0.045 <= e.hammer.handle_length <= 0.05 and e.hammer.handle_radius == pytest.approx(0.012)


def test_reset_to_restores_the_cabinet_pose(env):
    state, _ = assert_reset_to_restores_the_cabinet_pose(env, "exactly 'cabinet_pose'")
    with pytest.raises(ConfigError, match=r"cabinet_pose: expected a finite \(4,\)"):
        env.reset_to(state, {"cabinet_pose": np.zeros(3)})


def test_object_observations(env):
    frame = env.reset(seed=5)
    obs = env.last_obs
    e = env.robosuite_env
    np.testing.assert_allclose(obs["cabinet_pos"], e.cabinet_pose[:3])
    assert np.size(obs["drawer_joint_pos"]) == 1 and float(obs["drawer_joint_pos"]) == 0.0
    np.testing.assert_allclose(obs["gripper_to_hammer_pos"], obs["hammer_pos"] - frame["eef_pos"], atol=1e-9)
    handle = obs["drawer_handle_pos"]
    assert handle[2] == pytest.approx(0.905 + 0.076 + 0.04)


def test_expert_opens_fills_and_closes_the_drawer_in_small_steps(env):
    for seed in (0, 1):
        opened = []
        info = run_expert_in_small_steps(env, seed, lambda: opened.append(env.robosuite_env.drawer_qpos < -0.1))
        assert info["success"] and any(opened), f"seed {seed}"
