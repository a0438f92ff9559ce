"""MugCleanup D1: MimicGen's initial distribution, the cabinet pose as task state, the success check, the expert."""

import numpy as np
import pytest
from drawer import assert_reset_to_restores_the_cabinet_pose, place_in_drawer
from expert_run import assert_generated_demo_replays, run_expert_in_small_steps

from isp.sim.env import make_env
from isp.sim.experts.base import quat_wxyz_to_matrix, yaw_of
from isp.sim.tasks import TASKS
from isp.sim.tasks.cabinet import CabinetObject
from isp.sim.tasks.mug_cleanup_d1 import MUG_HALF_HEIGHT

BOTTOM_TOP = -0.04 + 0.008  # the drawer's bottom plate's top face in the drawer frame


@pytest.fixture(scope="module")
def env():
    env = make_env("mug_cleanup_d1", render=False)
    yield env
    env.close()


def _yaw(quat_wxyz: np.ndarray) -> float:
    return yaw_of(quat_wxyz_to_matrix(np.asarray(quat_wxyz)))


def _put_mug(env, drawer_q: float, local: tuple[float, float, float], tilt: float = 0.0) -> None:
    """Drawer slide at ``drawer_q``, the mug at ``local`` (drawer frame) turned with the cabinet and
    tilted by ``tilt`` about the world x axis; let it settle."""
    e = env.robosuite_env
    yaw = e.cabinet_pose[3]
    cy, sy, cx, sx = np.cos(yaw / 2), np.sin(yaw / 2), np.cos(tilt / 2), np.sin(tilt / 2)
    quat = [cx * cy, sx * cy, -sx * sy, cx * sy]  # Rx(tilt) Rz(yaw), wxyz
    place_in_drawer(env, e.cleanup_object.joints[0], drawer_q, local, quat, settle_steps=10)


def test_registered_as_tier_two_with_mimicgen_horizon():
    spec = TASKS["mug_cleanup_d1"]
    assert (spec.env_name, spec.horizon, spec.tier, spec.module) == (
        "MugCleanup_D1",
        500,
        2,
        "isp.sim.tasks.mug_cleanup_d1",
    )


def test_initial_state_distribution_is_mimicgens(env):
    e = env.robosuite_env
    assert isinstance(e.cabinet, CabinetObject)  # HammerCleanup's drawer cabinet
    poses, mugs = [], []
    for seed in range(8):
        env.reset(seed=seed)
        poses.append(env.task_state()["cabinet_pose"])
        mug = e.position("object")
        assert -0.25 <= mug[0] <= 0.15 and -0.3 <= mug[1] <= -0.15, mug
        assert mug[2] == pytest.approx(0.8 + MUG_HALF_HEIGHT) and e.mug_upright()
        assert e.drawer_qpos == 0.0 and not env.is_success()
        mugs.append([*mug[:2], _yaw(e.sim.data.body_xquat[e.mug_body_id])])
    poses = np.array(poses)
    assert np.all((poses[:, 0] >= -0.15) & (poses[:, 0] <= 0.05)) and np.all(
        (poses[:, 1] >= 0.25) & (poses[:, 1] <= 0.35)
    )
    np.testing.assert_allclose(poses[:, 2], 0.805)
    assert np.all(np.abs(poses[:, 3]) <= np.pi / 6 + 1e-9)
    assert np.ptp(poses[:, 3]) > 0.2 and np.ptp(np.array(mugs), axis=0).min() > 0.1  # actually random


def test_success_needs_the_mug_upright_in_the_closed_drawer(env):
    e = env.robosuite_env
    on_bottom = BOTTOM_TOP + MUG_HALF_HEIGHT + 0.002
    env.reset(seed=0)
    _put_mug(env, 0.0, (0.0, -0.01, on_bottom))
    assert e.mug_in_drawer() and e.mug_upright() and e.drawer_closed()
    assert env.is_success() and e.reward() == 1.0
    # near misses: the drawer pulled out; the mug lying on its side; the mug on the cabinet's roof
    env.reset(seed=0)
    _put_mug(env, -0.12, (0.0, -0.03, on_bottom))
    assert e.mug_in_drawer() and e.mug_upright() and not env.is_success()
    env.reset(seed=0)
    _put_mug(env, 0.0, (0.0, -0.01, BOTTOM_TOP + 0.03), tilt=np.pi / 2)
    assert e.mug_in_drawer() and not e.mug_upright() and not env.is_success()
    env.reset(seed=0)
    _put_mug(env, 0.0, (0.0, 0.05, 0.129 - 0.076 + MUG_HALF_HEIGHT + 0.002))
    assert e.drawer_closed() and e.mug_upright() and not e.mug_in_drawer() and not env.is_success()


def test_reset_to_restores_the_cabinet_pose(env):
    assert_reset_to_restores_the_cabinet_pose(env, "MugCleanup_D1 task state needs exactly 'cabinet_pose'")


def test_object_observations(env):
    frame = env.reset(seed=5)
    obs = env.last_obs
    e = env.robosuite_env
    np.testing.assert_allclose(obs["cabinet_pos"], e.cabinet_pose[:3])
    assert float(obs["drawer_joint_pos"]) == 0.0
    np.testing.assert_allclose(obs["gripper_to_object_pos"], obs["object_pos"] - frame["eef_pos"], atol=1e-9)
    assert obs["drawer_handle_pos"][2] == pytest.approx(0.805 + 0.076 + 0.04)


def test_holding_still_never_succeeds():
    from isp.sim.agents import HoldAgent
    from isp.sim.evaluate import evaluate

    result = evaluate(HoldAgent, "mug_cleanup_d1", [0], workers=1, env_kwargs={"horizon": 60}, progress=False)
    assert result.success_rate == 0.0 and result.episodes[0].steps == 60


@pytest.mark.parametrize("seed", [0, 6])
def test_expert_opens_fills_and_closes_the_drawer_in_small_steps(env, seed):
    opened = []
    info = run_expert_in_small_steps(env, seed, lambda: opened.append(env.robosuite_env.drawer_qpos < -0.1))
    assert info["success"] and any(opened)


@pytest.mark.slow
def test_generated_demo_passes_the_checks_and_replays_to_success(tmp_path):
    assert_generated_demo_replays("mug_cleanup_d1", tmp_path)
