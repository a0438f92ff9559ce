import numpy as np
import pytest

from isp.sim.env import make_env
from isp.sim.tasks import TASKS

YAW = np.pi / 2
Q_YAW = np.array([np.cos(YAW / 2), 0.0, 0.0, np.sin(YAW / 2)])  # wxyz, MimicGen's piece rotation
Q_ZERO = np.array([1.0, 0.0, 0.0, 0.0])
TABLE_Z = 0.8


@pytest.fixture(scope="module")
def env():
    env = make_env("three_piece_assembly_d0", render=False)
    yield env
    env.close()


def _place(env, name, pos, quat):
    inner = env.robosuite_env
    inner.sim.data.set_joint_qpos(getattr(inner, name).joints[0], np.concatenate([pos, quat]))
    inner.sim.forward()


def _settle(env, steps=30):
    for _ in range(steps):
        env.step(env.current_action())


def _yaw(quat_wxyz):
    w, _, _, z = quat_wxyz
    return 2 * np.arctan2(z, w)


def test_registered_as_a_second_tier_task():
    spec = TASKS["three_piece_assembly_d0"]
    assert (spec.env_name, spec.horizon, spec.tier, spec.module) == (
        "ThreePieceAssembly_D0",
        500,
        2,
        "isp.sim.tasks.three_piece_assembly_d0",
    )


def test_pieces_have_mimicgen_voxel_volumes(env):
    """Mass = voxel count x (2 unit)^3 x density: the boxes cover exactly MimicGen's voxel patterns."""
    inner = env.robosuite_env
    model = inner.sim.model
    expected = {"base": (16, 0.019, 10000.0), "piece_1": (15, 0.017, 100.0), "piece_2": (22, 0.02, 100.0)}
    for name, (voxels, unit, density) in expected.items():
        mass = model.body_mass[inner.obj_body_id[name]]
        assert mass == pytest.approx(voxels * (2 * unit) ** 3 * density, rel=1e-9), name
    np.testing.assert_allclose(inner.piece_2.total_size, (0.06, 0.06, 0.08))


def test_block_object_rejects_blocks_outside_the_grid():
    from robosuite.utils.mjcf_utils import CustomMaterial

    from isp.sim.tasks.three_piece_assembly_d0 import block_object

    wood = CustomMaterial(texture="WoodRed", tex_name="w", mat_name="w_mat")
    with pytest.raises(ValueError, match="bad: block 0"):
        block_object("bad", 0.01, (2, 2, 1), [((0, 0, 0), (3, 1, 1))], wood, 100.0)


def test_initial_states_stay_in_mimicgen_d0_ranges(env):
    inner = env.robosuite_env
    firsts = []
    for seed in range(8):
        env.reset(seed=seed)
        base, p1, p2 = (inner.position(n) for n in ("base", "piece_1", "piece_2"))
        quats = {n: inner.sim.data.body_xquat[inner.obj_body_id[n]] for n in ("base", "piece_1", "piece_2")}
        np.testing.assert_allclose(base, (0.0, 0.0, TABLE_Z + 0.001 + 0.019), atol=1e-9)
        assert _yaw(quats["base"]) == pytest.approx(0.0, abs=1e-9)
        for name, pos, half_height in (("piece_1", p1, 0.051), ("piece_2", p2, 0.08)):
            assert np.all(np.abs(pos[:2]) <= 0.22), (seed, name, pos)
            assert pos[2] == pytest.approx(TABLE_Z + 0.001 + half_height)
            assert _yaw(quats[name]) == pytest.approx(1.5708, abs=1e-9)
        # no two bounding circles overlap (base 0.134 m, piece 1 0.072 m, piece 2 0.085 m radius)
        r = {"base": np.hypot(0.095, 0.095), "p1": np.hypot(0.051, 0.051), "p2": np.hypot(0.06, 0.06)}
        assert np.linalg.norm(p1[:2] - base[:2]) > r["base"] + r["p1"]
        assert np.linalg.norm(p2[:2] - base[:2]) > r["base"] + r["p2"]
        assert np.linalg.norm(p2[:2] - p1[:2]) > r["p1"] + r["p2"]
        assert not inner._check_success()
        firsts.append(p1[:2])
    assert len({tuple(np.round(f, 6)) for f in firsts}) == 8


def test_success_when_assembled_and_not_in_near_misses(env):
    inner = env.robosuite_env
    env.reset(seed=0)
    assert not inner._check_success() and not inner._get_partial_task_metrics()["first_piece_assembled"]

    # piece 1 in the hole (off centre by 4 mm, within the 6 mm play), piece 2 over its ridge
    _place(env, "piece_1", np.array([0.004, 0.0, TABLE_Z + 0.053]), Q_YAW)
    _place(env, "piece_2", np.array([0.005, 0.001, TABLE_Z + 0.125]), Q_YAW)
    _settle(env)
    assert inner._get_partial_task_metrics() == {"first_piece_assembled": True, "task": True}
    assert inner.reward() == 1.0

    # near miss: piece 2 turned by 90 degrees sits on top of the ridge, far too high
    _place(env, "piece_2", np.array([0.004, 0.0, TABLE_Z + 0.19]), Q_ZERO)
    _settle(env)
    assert inner._get_partial_task_metrics() == {"first_piece_assembled": True, "task": False}

    # near miss: only piece 1 inserted, piece 2 still on the table
    _place(env, "piece_2", np.array([-0.2, 0.15, TABLE_Z + 0.081]), Q_YAW)
    _settle(env)
    assert inner._get_partial_task_metrics() == {"first_piece_assembled": True, "task": False}
    assert inner.reward() == 0.0

    # near miss: piece 2 correctly on piece 1, but piece 1 lies on the table beside the base
    _place(env, "piece_1", np.array([0.2, 0.2, TABLE_Z + 0.052]), Q_YAW)
    _place(env, "piece_2", np.array([0.2, 0.2, TABLE_Z + 0.125]), Q_YAW)
    _settle(env)
    assert not inner._get_partial_task_metrics()["first_piece_assembled"]
    assert not inner._check_success()


@pytest.mark.parametrize("seed", [1, 5])
def test_expert_assembles_the_three_pieces(env, seed):
    from isp.sim.experts import make_expert

    expert = make_expert(env)
    env.reset(seed=seed)
    expert.reset()
    for _ in range(env.horizon):
        _, _, done, info = env.step(expert.act())
        if done:
            break
    assert info["success"], f"seed {seed}: expert failed within {env.horizon} steps"
    assert env.timestep < env.horizon
