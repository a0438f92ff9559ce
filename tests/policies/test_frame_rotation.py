"""World-frame rotations in closed loop: the spec parser, the wrapper's maps, and ISP's invariance.

The closed-loop test runs the same seeded lift episode three times with fixed weights and fixed
diffusion noise: unrotated, in the world frame rotated by an element g of the policy's group H
(noise rotated with g), and by a rotation outside H. The executed actions must match the
unrotated ones for g in H; for the rotation outside H the difference is printed (and must not
vanish, or the test could not tell the two apart).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import isp
from isp.errors import ConfigError
from isp.geometry.actions import rotate_action
from isp.geometry.groups import icosahedral_group, symmetry_group
from isp.policies.agent import PolicyAgent
from isp.policies.frame_rotation import (
    FrameRotatedAgent,
    axis_rotation,
    distance_to_group,
    in_symmetry_group,
    parse_frame_rotation,
    rotate_actions,
    rotate_frame,
    rotation_file_name,
)
from isp.sim.agents import ActionRecorder
from isp.sim.env import make_env
from isp.sim.evaluate import run_episode


def test_group_membership():
    """I60's elements and products are in I60; z:45 is in C8 and not in I60; a near miss is out."""
    I60, C8 = (symmetry_group(name).numpy() for name in ("I60", "C8"))
    assert max(distance_to_group(I60[i] @ I60[j], I60) for i in range(60) for j in (1, 13, 59)) < 1e-12
    assert in_symmetry_group(parse_frame_rotation("z:45"), C8) and not in_symmetry_group(
        parse_frame_rotation("z:45"), I60
    )
    assert in_symmetry_group(parse_frame_rotation("x:90,y:90"), I60) and not in_symmetry_group(
        parse_frame_rotation("x:90,y:90"), C8
    )
    near = parse_frame_rotation("z:45.01")  # 1e-4 rad from an element: its entries differ by about that
    assert 5e-5 < distance_to_group(near, C8) < 2e-4 and not in_symmetry_group(near, C8)


def test_specs():
    np.testing.assert_allclose(parse_frame_rotation("z:90"), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(parse_frame_rotation("x:30, z:45"), axis_rotation("z", 45) @ axis_rotation("x", 30))
    half = math.sqrt(0.5)
    np.testing.assert_allclose(parse_frame_rotation("quat:0,0,2,2"), parse_frame_rotation(f"quat:0,0,{half},{half}"))
    np.testing.assert_allclose(parse_frame_rotation("quat:0,0,1,1"), parse_frame_rotation("z:90"), atol=1e-12)
    np.testing.assert_array_equal(parse_frame_rotation("i60:7"), icosahedral_group()[7].numpy())
    np.testing.assert_array_equal(parse_frame_rotation("i60:0"), np.eye(3))
    for bad in ("z90", "w:30", "z:ninety", "quat:1,2,3", "quat:0,0,0,0", "i60:60", "i60:-1"):
        with pytest.raises(ConfigError, match="frame rotation"):
            parse_frame_rotation(bad)


class PoseEcho:
    """Commands its current (seen) pose: in any rotated frame the executed action must be the true pose."""

    def reset(self) -> None:
        pass

    def act(self, frame):
        R = isp.geometry.rotations.quat_to_matrix(np.asarray(frame["eef_quat"], dtype=np.float64))
        return np.concatenate([frame["eef_pos"], R[:, 0], R[:, 1], [1.0]])[None]


def test_the_wrapper_maps_frames_and_actions_consistently():
    rng = np.random.default_rng(0)
    q = rng.normal(size=4)
    frame = {"eef_pos": rng.normal(size=3), "eef_quat": q / np.linalg.norm(q), "gripper_qpos": rng.normal(size=2)}
    center = np.array([0.1, -0.2, 0.8])
    g = parse_frame_rotation("x:30,y:-50,z:110")
    seen = rotate_frame(frame, g, center)
    np.testing.assert_allclose(seen["eef_pos"], center + g @ (frame["eef_pos"] - center), atol=1e-12)
    np.testing.assert_array_equal(seen["gripper_qpos"], frame["gripper_qpos"])
    executed = FrameRotatedAgent(PoseEcho(), g, center).act(frame)
    np.testing.assert_allclose(executed, PoseEcho().act(frame), atol=1e-12)
    a = rng.normal(size=(5, 10))
    np.testing.assert_allclose(rotate_actions(rotate_actions(a, g, center), g.T, center), a, atol=1e-12)
    with pytest.raises(ValueError, match="rotation matrix"):
        FrameRotatedAgent(PoseEcho(), 2 * np.eye(3), center)


class FixedNoiseAgent(PolicyAgent):
    """A PolicyAgent whose k-th prediction uses the k-th of a fixed list of noise tensors."""

    def __init__(self, policy, noises):
        super().__init__(policy)
        self.noises, self.calls = noises, 0

    def reset(self) -> None:
        super().reset()
        self.calls = 0

    def act(self, frame):
        self.observe(frame)
        with torch.inference_mode():
            action = self.policy.predict_action(self.observation(), noise=self.noises[self.calls])
        self.calls += 1
        return action[0].double().numpy()


STEPS = 16  # two chunks of 8


@pytest.fixture(scope="module")
def lift_env():
    env = make_env(task="lift", image_size=48, horizon=STEPS)
    yield env
    env.close()


@pytest.mark.parametrize(
    "name, inside, outside",
    [("isp_so2", "z:45", "z:30"), ("isp_so3", "i60:13", "x:20,z:30")],
)
def test_isp_closed_loop_is_invariant_to_frame_rotations_in_its_group(name, inside, outside, lift_env):
    torch.manual_seed(0)
    policy = isp.make_policy(name, "small").eval()
    policy.set_sampler("ddim", 3)
    policy.normalizer_center.copy_(torch.tensor([0.02, -0.01, 0.85]))  # off the origin: the centre must be used
    center = policy.normalizer.center
    shape = (4, 1, policy.config.horizon, 10)
    noises = [torch.randn(shape, generator=torch.Generator().manual_seed(k)) for k in range(STEPS)]

    def executed(spec: str | None) -> np.ndarray:
        if spec is None:
            agent = ActionRecorder(FixedNoiseAgent(policy, noises))
        else:
            g = parse_frame_rotation(spec)
            rotated = [rotate_action(z, torch.from_numpy(g).float()) for z in noises]  # the noise's law is unchanged
            agent = ActionRecorder(FrameRotatedAgent(FixedNoiseAgent(policy, rotated), g, center))
        result = run_episode(lift_env, agent, seed=3)
        assert result.steps == STEPS
        return np.concatenate(agent.chunks)  # what reached the controller, in the true world frame

    g = parse_frame_rotation(inside)
    H = policy.symmetry_group().double().numpy()
    assert in_symmetry_group(g, H), f"{inside} is not an element of {name}'s group"
    assert distance_to_group(parse_frame_rotation(outside), H) > 0.1
    plain = executed(None)
    in_group = np.abs(executed(inside) - plain).max()
    off_group = np.abs(executed(outside) - plain).max()
    print(
        f"\n{name}: max |executed - unrotated| over {STEPS} steps: {in_group:.2e} for {inside} (in H), "
        f"{off_group:.2e} for {outside} (outside H)"
    )
    assert in_group < 1e-4
    assert off_group > 1e-3


def test_rotation_file_names_tell_rotations_apart_and_ignore_spelling():
    """``isp eval`` and ``isp study`` name their rotated evaluations by these: two rotations never share one."""
    specs = ("z:45", "z:-45", "z:4.5", "x:90,y:90", "y:90,x:90", "quat:0,0,1,1", "i60:7")
    names = [rotation_file_name(text) for text in specs]
    assert len(set(names)) == len(specs)
    assert rotation_file_name(" Z: 45 ") == rotation_file_name("z:45") == "z=45"
    assert all("/" not in name and ":" not in name and " " not in name for name in names)
