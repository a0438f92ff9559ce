"""Action conversion against scipy rotations, wrap-around near pi, and reading the controller mode."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from isp.data.actions import actions_to_10d, controller_mode, rot6d_orthonormality_error
from isp.data.synthetic import controller_env_args


def test_7d_to_10d_matches_scipy():
    rng = np.random.default_rng(0)
    rot = Rotation.random(200, random_state=1)
    # include angles up to 2 pi: rotation vectors outside [0, pi] describe valid rotations too
    rotvec = rot.as_rotvec()
    rotvec[:50] = (
        rotvec[:50] / np.linalg.norm(rotvec[:50], axis=1, keepdims=True) * rng.uniform(np.pi, 2 * np.pi, (50, 1))
    )
    actions = np.concatenate([rng.normal(size=(200, 3)), rotvec, rng.uniform(-1, 1, (200, 1))], 1)
    out = actions_to_10d(actions)
    matrix = Rotation.from_rotvec(rotvec).as_matrix()
    np.testing.assert_allclose(out[:, :3], actions[:, :3], atol=0)
    np.testing.assert_allclose(out[:, 3:6], matrix[:, :, 0], atol=1e-12)
    np.testing.assert_allclose(out[:, 6:9], matrix[:, :, 1], atol=1e-12)
    np.testing.assert_allclose(out[:, 9], actions[:, 6], atol=0)
    assert rot6d_orthonormality_error(out[:, 3:9]).max() < 1e-12


def test_10d_passes_through():
    a = np.random.default_rng(0).normal(size=(5, 10))
    np.testing.assert_array_equal(actions_to_10d(a), a)
    with pytest.raises(ValueError, match="shape"):
        actions_to_10d(np.zeros((5, 8)))


def test_rotvec_flip_near_pi_gives_continuous_columns():
    """A rotation through angle pi about a fixed axis: the stored rotation vector jumps from about
    +pi n to about -pi n, but the converted columns move smoothly."""
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    angles = np.linspace(np.pi - 0.05, np.pi + 0.05, 41)
    rotvec = Rotation.from_rotvec(angles[:, None] * axis).as_rotvec()  # scipy wraps into [0, pi]
    assert np.abs(np.diff(rotvec, axis=0)).max() > 5.0  # the raw vectors do flip
    actions = np.concatenate([np.zeros((41, 3)), rotvec, np.zeros((41, 1))], 1)
    cols = actions_to_10d(actions)[:, 3:9]
    step = np.abs(np.diff(cols, axis=0)).max()
    assert step < 0.01, step
    expected = Rotation.from_rotvec(angles[:, None] * axis).as_matrix()
    np.testing.assert_allclose(cols[:, :3], expected[:, :, 0], atol=1e-12)


def test_orthonormality_error_detects_bad_columns():
    good = actions_to_10d(np.array([[0, 0, 0, 0.1, 0.2, 0.3, 1.0]]))[:, 3:9]
    assert rot6d_orthonormality_error(good)[0] < 1e-12
    scaled = good.copy()
    scaled[:, :3] *= 1.1
    skew = good.copy()
    skew[:, 3:] = good[:, :3]  # second column equal to the first
    assert rot6d_orthonormality_error(scaled)[0] == pytest.approx(0.1, abs=1e-9)
    assert rot6d_orthonormality_error(skew)[0] == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize(
    "env_args, mode",
    [
        (controller_env_args(delta=False), "absolute"),
        (controller_env_args(delta=True), "delta"),
        ({"env_kwargs": {"controller_configs": {"type": "OSC_POSE", "control_delta": False}}}, "absolute"),
        ({"env_kwargs": {"controller_configs": {"type": "OSC_POSE", "control_delta": True}}}, "delta"),
        ({"env_kwargs": {"controller_configs": {"type": "OSC_POSE"}}}, "delta"),  # robosuite default
        (
            {"env_kwargs": {"controller_configs": {"type": "BASIC", "body_parts": {"right": {"type": "OSC_POSE"}}}}},
            "delta",
        ),
        (
            {
                "env_kwargs": {
                    "controller_configs": {"body_parts": {"right": {"type": "OSC_POSE", "input_type": "absolute"}}}
                }
            },
            "absolute_base",
        ),
        (
            {
                "env_kwargs": {
                    "controller_configs": {
                        "body_parts": {
                            "right": {"type": "OSC_POSE", "input_type": "absolute", "input_ref_frame": "base"}
                        }
                    }
                }
            },
            "absolute_base",
        ),
        ({"env_name": "Lift", "env_kwargs": {}}, "unknown"),
        (None, "unknown"),
    ],
)
def test_controller_mode(env_args, mode):
    assert controller_mode(env_args) == mode


def test_10d_to_rotvec_to_10d_round_trip():
    """The 10-D layout converted back to robosuite's 7-D input (as the simulator does) and forward again."""
    from isp.geometry.rotations import matrix_to_rotvec, rot6d_to_matrix

    rot = Rotation.random(100, random_state=3).as_matrix()
    a10 = np.concatenate(
        [np.random.default_rng(1).normal(size=(100, 3)), rot[:, :, 0], rot[:, :, 1], np.ones((100, 1))], 1
    )
    rotvec = matrix_to_rotvec(rot6d_to_matrix(a10[:, 3:9]))
    np.testing.assert_allclose(Rotation.from_rotvec(rotvec).as_matrix(), rot, atol=1e-12)
    a7 = np.concatenate([a10[:, :3], rotvec, a10[:, 9:]], 1)
    np.testing.assert_allclose(actions_to_10d(a7), a10, atol=1e-12)
