"""The baselines behind make_policy: Diffusion Policy, EquiDiff (C8) and ACT, at their tiny presets."""

import pytest
import torch
from transfer_log import count_transfers

import isp
from isp.errors import ConfigError
from isp.geometry.actions import rotate_action, rotate_observation
from isp.geometry.groups import cyclic_group_z
from isp.geometry.normalization import PositionNormalizer
from isp.geometry.rotations import matrix_to_quat, random_rotations, rot6d_to_matrix, rotation_about_z
from isp.policies.config import build_config
from isp.policies.diffusion_policy import DiffusionPolicyConfig

METHODS = ["diffusion_policy", "equidiff", "act"]
CENTER = torch.tensor([0.0, 0.0, 0.8])


def make_obs(B, T, generator, size=36, dtype=torch.float32):
    return {
        "image": torch.randint(0, 256, (B, T, 3, size, size), generator=generator, dtype=torch.uint8),
        "eef_pos": (torch.randn(B, T, 3, generator=generator, dtype=torch.float64) * 0.1 + CENTER).to(dtype),
        "eef_quat": matrix_to_quat(random_rotations(B * T, generator)).reshape(B, T, 4).to(dtype),
        "gripper_qpos": (torch.rand(B, T, 2, generator=generator, dtype=torch.float64) * 0.04).to(dtype),
    }


def make_action(B, H, generator):
    rot = random_rotations(B * H, generator).float().reshape(B, H, 3, 3)
    pos = torch.randn(B, H, 3, generator=generator) * 0.1 + CENTER
    grip = torch.rand(B, H, 1, generator=generator) * 2 - 1
    return torch.cat([pos, rot[..., 0], rot[..., 1], grip], -1)


def tiny(name, **overrides):
    """The tiny preset at 32x32 images (tests feed 36x36: the policy crops)."""
    torch.manual_seed(0)
    policy = isp.make_policy(name, "tiny", **{"image_shape": (3, 32, 32), **overrides})
    policy.set_normalizer(PositionNormalizer(tuple(CENTER.tolist()), 0.3))
    return policy


def batch_for(policy, B, generator):
    c = policy.config
    return {"obs": make_obs(B, c.n_obs_steps, generator), "action": make_action(B, c.horizon, generator)}


def assert_valid_actions(action, policy, B):
    assert action.shape == (B, policy.config.n_action_steps, 10)
    assert torch.isfinite(action).all()
    rot = rot6d_to_matrix(action[..., 3:9])
    torch.testing.assert_close(action[..., 3:6], rot[..., 0], atol=1e-5, rtol=0)
    torch.testing.assert_close(action[..., 6:9], rot[..., 1], atol=1e-5, rtol=0)


def predict(policy, obs, seed=0):
    return policy.predict_action(obs, generator=torch.Generator().manual_seed(seed))


def fit_at_fixed_draws(policy, batch, steps: int = 20, lr: float = 3e-3) -> tuple[float, float]:
    """The loss before and after ``steps`` AdamW steps on one batch with the SAME noise, steps, crops
    and dropout every time (a fixed regression problem)."""

    def loss_at_fixed_draws():
        torch.manual_seed(42)
        return policy.compute_loss(batch)

    with torch.no_grad():
        before = loss_at_fixed_draws().item()
    optimiser = torch.optim.AdamW(policy.parameters(), lr=lr)
    for _ in range(steps):
        optimiser.zero_grad()
        loss_at_fixed_draws().backward()
        optimiser.step()
    with torch.no_grad():
        return before, loss_at_fixed_draws().item()


@pytest.mark.parametrize("name", METHODS)
def test_training_lowers_the_loss(name, generator):
    """A few AdamW steps on one tiny batch with the SAME noise, steps, crops and dropout every time
    (a fixed regression problem) must cut the loss."""
    policy = tiny(name)
    batch = batch_for(policy, 4, generator)

    before, after = fit_at_fixed_draws(policy, batch)
    print(f"{name}: loss {before:.4f} -> {after:.4f}")
    assert after < 0.5 * before, (before, after)


@pytest.mark.parametrize("name", METHODS)
def test_predict_action_and_save_load(name, generator, tmp_path):
    policy = tiny(name).eval()
    obs = make_obs(3, policy.config.n_obs_steps, generator)
    action = predict(policy, obs)
    assert_valid_actions(action, policy, 3)
    assert torch.equal(action, predict(policy, obs))  # deterministic given the seed
    policy.save_pretrained(tmp_path / name)
    loaded = isp.load_policy(tmp_path / name, expected_policy=name)
    assert type(loaded) is type(policy) and loaded.config == policy.config
    assert torch.equal(predict(loaded, obs), action)


@pytest.mark.parametrize("name", ["diffusion_policy", "equidiff"])
def test_flow_matching_trains_predicts_and_round_trips(name, generator, tmp_path):
    """The base class's flow-matching objective on each baseline: the velocity loss at fixed draws
    falls, and the midpoint sampler gives valid, seeded actions that survive save / load."""
    policy = tiny(name, objective="flow_matching", flow_integrator="midpoint", num_inference_steps=2)
    batch = batch_for(policy, 4, generator)

    before, after = fit_at_fixed_draws(policy, batch)
    print(f"{name} flow matching: loss {before:.4f} -> {after:.4f}")
    assert after < 0.5 * before, (before, after)
    policy.eval()
    obs = make_obs(3, policy.config.n_obs_steps, generator)
    action = predict(policy, obs)
    assert_valid_actions(action, policy, 3)
    assert torch.equal(action, predict(policy, obs))
    policy.save_pretrained(tmp_path / name)
    loaded = isp.load_policy(tmp_path / name, expected_policy=name)
    assert loaded.config == policy.config and loaded.config.objective == "flow_matching"
    assert torch.equal(predict(loaded, obs), action)


@pytest.mark.parametrize("name", ["diffusion_policy", "equidiff"])
def test_sampling_copies_nothing_to_the_device_per_step(name, generator):
    policy = tiny(name).eval()
    obs = make_obs(1, policy.config.n_obs_steps, generator)
    assert count_transfers(policy, obs, 4, "ddim") == ["aten._to_copy.default"]  # the CPU-drawn noise, once


def test_presets_and_defaults():
    config = build_config(DiffusionPolicyConfig)
    assert config.down_dims == (256, 512, 1024) and config.resnet_width == 64 and config.num_keypoints == 32
    assert build_config(DiffusionPolicyConfig, "large").down_dims == (512, 1024, 2048)
    act = isp.policies.base.policy_class("act").config_class()
    assert (
        act.hidden_dim,
        act.enc_layers,
        act.dec_layers,
        act.nheads,
        act.dim_feedforward,
        act.latent_dim,
        act.kl_weight,
    ) == (
        512,
        4,
        7,
        8,
        3200,
        32,
        10.0,
    )
    equidiff = isp.policies.base.policy_class("equidiff").config_class()
    assert equidiff.group_order == 8 and equidiff.down_dims == (512, 1024, 2048)


def test_the_cpu_presets_see_and_act_alike():
    """The study compares DP with ISP at their ``cpu`` presets: same observation, action frame,
    input size, target and sampler, so only the networks differ."""
    keys = (
        "n_obs_steps",
        "observed_position",
        "action_frame",
        "image_shape",
        "prediction_type",
        "num_inference_steps",
        "horizon",
        "n_action_steps",
    )
    configs = [isp.make_policy(name, "cpu").config for name in ("diffusion_policy", "isp_so2", "isp_so3")]
    assert len({tuple(getattr(c, k) for k in keys) for c in configs}) == 1, [
        {k: getattr(c, k) for k in keys} for c in configs
    ]


def _relative_error(policy, obs, noisy, k, g):
    out = policy.denoise(obs, noisy, k)
    moved = policy.denoise(rotate_observation(obs, g), rotate_action(noisy, g), k)
    return ((moved - rotate_action(out, g)).norm() / out.norm()).item()


def test_equidiff_is_c8_equivariant(generator):
    """denoise(g O, g a, k) = g denoise(O, a, k) for all g in C8 (image held fixed), float64."""
    policy = tiny("equidiff").double().eval()
    group = policy.symmetry_group()
    torch.testing.assert_close(group, cyclic_group_z(8))
    obs = make_obs(2, policy.config.n_obs_steps, generator, size=32, dtype=torch.float64)
    obs["eef_pos"] = obs["eef_pos"] - CENTER.double()  # denoise takes normalised obs: rotate about 0
    noisy = torch.randn(2, policy.config.horizon, 10, generator=generator, dtype=torch.float64)
    k = torch.tensor([3, 77])
    errors = [_relative_error(policy, obs, noisy, k, g) for g in group]
    print("EquiDiff C8 errors:", " ".join(f"{e:.1e}" for e in errors))
    assert max(errors) <= 1e-8
    outside = [
        _relative_error(policy, obs, noisy, k, g) for g in [rotation_about_z(0.3), *random_rotations(2, generator)]
    ]
    print("EquiDiff errors outside C8 (z 0.3 rad, 2 random):", " ".join(f"{e:.2e}" for e in outside))
    assert min(outside) > 1e-4  # not equivariant there (measured 4.8e-3 for the 0.3 rad turn)


def test_diffusion_policy_claims_no_symmetry(generator):
    policy = tiny("diffusion_policy").double().eval()
    torch.testing.assert_close(policy.symmetry_group(), torch.eye(3, dtype=torch.float64)[None])
    obs = make_obs(2, policy.config.n_obs_steps, generator, size=32, dtype=torch.float64)
    obs["eef_pos"] = obs["eef_pos"] - CENTER.double()
    noisy = torch.randn(2, policy.config.horizon, 10, generator=generator, dtype=torch.float64)
    error = _relative_error(policy, obs, noisy, torch.tensor([3, 77]), rotation_about_z(torch.pi / 2))
    print(f"Diffusion Policy error under a 90-degree z rotation: {error:.2e}")
    assert error > 1e-3  # the equivariance check can tell a non-equivariant network


def test_act_temporal_ensembling(generator, monkeypatch):
    policy = tiny("act", temporal_ensemble=True, n_action_steps=2, horizon=4).eval()
    obs = make_obs(1, 1, generator)
    chunks = iter([make_action(1, 4, generator) for _ in range(3)])
    stored = []

    def fake_chunk(_obs):
        stored.append(next(chunks))
        return stored[-1]

    monkeypatch.setattr(policy, "predict_chunk", fake_chunk)
    first = policy.predict_action(obs)
    torch.testing.assert_close(first[..., :3], stored[0][:, :2, :3])
    second = policy.predict_action(obs)  # steps 2, 3: chunk 0 (its steps 2, 3) and chunk 1 (its steps 0, 1)
    w = torch.exp(-0.01 * torch.arange(2.0))
    w = w / w.sum()
    expected = w[0] * stored[0][:, 2:4] + w[1] * stored[1][:, 0:2]
    torch.testing.assert_close(second[..., :3], expected[..., :3])
    torch.testing.assert_close(second[..., 9], expected[..., 9])
    assert_valid_actions(second, policy, 1)
    assert len(policy._ensemble) == 1  # chunk 0 covers no future step any more
    policy.reset()
    third = policy.predict_action(obs)
    torch.testing.assert_close(third[..., :3], stored[2][:, :2, :3])


def test_diffusion_policy_delta_predicts_in_the_gripper_frame(generator):
    """Appendix G's Diffusion Policy row: the network's chunk is relative to the current gripper pose,
    so it does not change when the world (observation and actions) is rotated; the round trip is exact."""
    assert build_config(DiffusionPolicyConfig, "delta").action_frame == "gripper"
    policy = tiny("diffusion_policy", action_frame="gripper").double()
    c = policy.config
    obs = policy.normalize_obs(make_obs(3, c.n_obs_steps, generator, dtype=torch.float64))
    action = policy.normalize_action(make_action(3, c.horizon, generator).double())
    model = policy.action_to_model(obs, action)
    torch.testing.assert_close(policy.action_from_model(obs, model), action, atol=1e-12, rtol=0)
    g = random_rotations(1, generator)[0].double()
    moved = policy.action_to_model(rotate_observation(obs, g), rotate_action(action, g))
    torch.testing.assert_close(moved, model, atol=1e-12, rtol=0)
    # at the current pose the relative chunk is the identity pose
    here = torch.cat(
        [
            obs["eef_pos"][:, -1:],
            policy.current_pose(obs)[1][..., 0],
            policy.current_pose(obs)[1][..., 1],
            action[:, :1, 9:],
        ],
        -1,
    )
    torch.testing.assert_close(
        policy.action_to_model(obs, here)[..., :9],
        torch.tensor([0.0] * 3 + [1, 0, 0, 0, 1, 0]).double().expand(3, 1, 9),
        atol=1e-12,
        rtol=0,
    )
    world = tiny("diffusion_policy")
    assert torch.equal(world.action_to_model(obs, action), action)
    assert torch.isfinite(policy.compute_loss(batch_for(policy, 2, generator)))


@pytest.mark.parametrize("name", ["diffusion_policy", "equidiff", "isp_so2"])
def test_noise_draws_equal_the_loss_of_the_repeated_batch(name, generator):
    """k noise draws per chunk = the one-draw loss of the batch with every sample repeated k times
    (same RNG stream): the condition is repeated in the layout the denoiser expects."""
    k = 3
    policy = tiny(name, noise_draws=k).double().eval()  # eval: central crop, no random augmentation
    batch = batch_for(policy, 2, generator)
    batch["obs"] = {key: v if key == "image" else v.double() for key, v in batch["obs"].items()}
    batch["action"] = batch["action"].double()
    torch.manual_seed(7)
    loss = policy.compute_loss(batch)
    repeated = {
        "obs": {key: v.repeat_interleave(k, 0) for key, v in batch["obs"].items()},
        "action": batch["action"].repeat_interleave(k, 0),
    }
    policy.config.noise_draws = 1
    torch.manual_seed(7)
    expected = policy.compute_loss(repeated)
    torch.testing.assert_close(loss, expected, rtol=1e-10, atol=0)
    torch.manual_seed(8)  # a different draw gives a different loss: the comparison can fail
    assert abs(policy.compute_loss(repeated).item() - expected.item()) > 1e-6


def test_noise_draws_must_be_positive():
    with pytest.raises(ConfigError, match="noise_draws"):
        tiny("diffusion_policy", noise_draws=0)


@pytest.mark.parametrize("name", ["diffusion_policy", "isp_so2"])
def test_position_noise_offsets_what_the_encoder_sees_in_training_only(name, generator, monkeypatch):
    sigma = 0.03
    policy = tiny(name, position_noise=sigma, n_obs_steps=2)
    seen = []
    encode = policy.encode_obs
    monkeypatch.setattr(policy, "encode_obs", lambda obs: seen.append(obs["eef_pos"].clone()) or encode(obs))
    batch = batch_for(policy, 256, generator)
    clean = policy.normalize_obs(batch["obs"])["eef_pos"]
    policy.train()
    policy.compute_loss(batch)
    offset = seen[-1] - clean
    torch.testing.assert_close(offset[:, 0], offset[:, 1], atol=1e-6, rtol=0)  # one offset per sample: motion kept
    std = float(offset[:, 0].std()) * float(policy.normalizer_scale)  # back in metres
    assert abs(std - sigma) < 0.1 * sigma, std
    policy.eval()
    policy.compute_loss(batch)
    torch.testing.assert_close(seen[-1], clean, atol=0, rtol=0)
    with pytest.raises(ConfigError, match="position_noise"):
        tiny(name, position_noise=-0.01)


@pytest.mark.parametrize("name", ["diffusion_policy", "isp_so2"])
@pytest.mark.parametrize("mode", ["motion", "none"])
def test_observed_position_hides_where_the_hand_is(name, mode, generator):
    """With ``observed_position`` "motion" or "none" and chunks relative to the hand
    (``action_frame=eef_offset``), moving the whole observed path by d moves the predicted chunk by
    exactly d: the encoder cannot see where the hand is. With "absolute" it can (the check can fail)."""
    shift = torch.tensor([0.05, -0.03, 0.02], dtype=torch.float64)
    obs = make_obs(2, 2, generator, dtype=torch.float64)
    moved = {**obs, "eef_pos": obs["eef_pos"] + shift}
    gaps = {}
    for observed in (mode, "absolute"):
        policy = tiny(name, observed_position=observed, action_frame="eef_offset", n_obs_steps=2).double().eval()
        action, action_moved = predict(policy, obs), predict(policy, moved)
        moved_back = torch.cat([action_moved[..., :3] - shift, action_moved[..., 3:]], -1)
        gaps[observed] = float((moved_back - action).abs().max())
    assert gaps[mode] < 1e-9, gaps
    assert gaps["absolute"] > 1e-4, gaps


def test_observed_motion_is_relative_to_the_last_step(generator, monkeypatch):
    policy = tiny("diffusion_policy", observed_position="motion", n_obs_steps=2)
    seen = []
    encode = policy.encode_obs
    monkeypatch.setattr(policy, "encode_obs", lambda obs: seen.append(obs["eef_pos"].clone()) or encode(obs))
    batch = batch_for(policy, 4, generator)
    clean = policy.normalize_obs(batch["obs"])["eef_pos"]
    policy.compute_loss(batch)
    torch.testing.assert_close(seen[-1], clean - clean[:, -1:], atol=1e-6, rtol=0)
    with pytest.raises(ConfigError, match="observed_position"):
        tiny("diffusion_policy", observed_position="relative")
    with pytest.raises(ConfigError, match="position_noise"):
        tiny("diffusion_policy", observed_position="none", position_noise=0.01)
