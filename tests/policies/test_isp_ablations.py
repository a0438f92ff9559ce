"""ISP ablation switches (paper Table 3, Appendix G): each builds, trains, predicts and round-trips;
the ablations that keep H-equivariance keep it exactly, the delta variant is exactly invariant."""

import pytest
import torch
from test_isp import relative_errors
from transfer_log import count_transfers

import isp
from isp.errors import ConfigError
from isp.geometry.actions import rotate_action, rotate_observation
from isp.geometry.normalization import PositionNormalizer
from isp.geometry.rotations import matrix_to_quat, random_rotations, rotation_about_z
from isp.nn.sphere import ImageToSphereEncoder
from isp.policies.config import build_config
from isp.policies.isp import ABLATIONS, IspSO2Config, IspSO3Config, ResNetSphereEncoder

CENTER = torch.tensor([0.1, -0.2, 0.8], dtype=torch.float64)
SWITCHES = {**ABLATIONS, "no_sphere_resnet": {"sphere": False, "image_encoder": "resnet"}}


def make(name, dtype=torch.float64, **switches):
    torch.manual_seed(0)
    policy = isp.make_policy(name, "tiny", **switches).to(dtype)
    policy.set_normalizer(PositionNormalizer(tuple(CENTER.tolist()), 0.3))
    policy.set_sampler("ddim", 3)
    return policy


def assert_image_matters(policy, obs, generator):
    """The image path is live: another image changes the prediction (a dead encoder would hide bugs)."""
    B = obs["eef_pos"].shape[0]
    noisy = torch.randn(B, policy.config.horizon, 10, generator=generator, dtype=torch.float64)
    other = {**obs, "image": torch.rand(obs["image"].shape, generator=generator, dtype=torch.float64)}
    k = torch.full((B,), 10)
    with torch.no_grad():
        a, b = policy.denoise(obs, noisy, k), policy.denoise(other, noisy, k)
    assert (a - b).norm() > 1e-4 * a.norm()


def world_obs(config, B, generator, size=48):
    """World-unit float64 observation; images larger than the network's (cropped by the policy)."""
    T = config.n_obs_steps
    return {
        "image": torch.rand(B, T, 3, size, size, generator=generator, dtype=torch.float64),
        "eef_pos": CENTER + 0.1 * torch.randn(B, T, 3, generator=generator, dtype=torch.float64),
        "eef_quat": matrix_to_quat(random_rotations(B * T, generator)).reshape(B, T, 4),
        "gripper_qpos": 0.04 * torch.rand(B, T, 2, generator=generator, dtype=torch.float64),
    }


def world_action(config, B, generator):
    L = config.horizon
    R = random_rotations(B * L, generator).reshape(B, L, 3, 3)
    p = CENTER + 0.1 * torch.randn(B, L, 3, generator=generator, dtype=torch.float64)
    return torch.cat([p, R[..., 0], R[..., 1], torch.rand(B, L, 1, generator=generator, dtype=torch.float64)], -1)


@pytest.mark.parametrize("ablation", sorted(SWITCHES))
def test_ablation_trains_predicts_and_round_trips(ablation, generator, tmp_path):
    name = "isp_so3" if ablation == "no_sphere_resnet" else "isp_so2"
    policy = make(name, torch.float32, **SWITCHES[ablation]).train()  # float32: training speed
    c = policy.config
    batch = {"obs": world_obs(c, 2, generator), "action": world_action(c, 2, generator)}

    def loss():
        torch.manual_seed(1)  # the same noise, steps and crops every time: a fixed regression problem
        return policy.compute_loss(batch)

    optimiser = torch.optim.Adam(policy.parameters(), lr=2e-3)
    losses = []
    for _ in range(10):
        optimiser.zero_grad()
        value = loss()
        value.backward()
        if not losses:
            bad = [n for n, p in policy.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
            assert not bad, f"parameters without a finite gradient: {bad}"
        optimiser.step()
        losses.append(value.item())
    with torch.no_grad():
        losses.append(loss().item())
    print(f"\n{name} {ablation}: loss {losses[0]:.4f} -> {losses[-1]:.4f}")
    assert all(map(torch.isfinite, map(torch.tensor, losses))) and losses[-1] < 0.95 * losses[0]

    policy.eval()
    action = policy.predict_action(batch["obs"], generator=torch.Generator().manual_seed(2))
    assert action.shape == (2, c.n_action_steps, 10) and torch.isfinite(action).all()
    c0, c1 = action[..., 3:6], action[..., 6:9]
    assert torch.allclose(c0.norm(dim=-1), torch.ones(()), atol=1e-5)
    assert torch.allclose(c1.norm(dim=-1), torch.ones(()), atol=1e-5)
    assert (c0 * c1).sum(-1).abs().max() < 1e-5
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = isp.load_policy(tmp_path / "ckpt", expected_policy=name)
    assert loaded.config == policy.config
    assert torch.equal(loaded.predict_action(batch["obs"], generator=torch.Generator().manual_seed(2)), action)


@pytest.mark.parametrize("ablation", ["no_sphere", "no_equivariant_encoder"])
def test_ablations_that_keep_equivariance_are_exactly_H_equivariant(ablation):
    name = "isp_so3"  # Table 3 ablates ISP-SO(3); C8 (isp_so2) uses the same modules
    policy = make(name, **ABLATIONS[ablation]).eval()
    H = policy.symmetry_group()
    assert len(H) == 60
    generator = torch.Generator().manual_seed(3)
    assert_image_matters(policy, world_obs(policy.config, 1, generator, 44), generator)
    in_group = relative_errors(policy, H, generator)
    outside = relative_errors(policy, random_rotations(3, generator), generator)
    print(
        f"\n{name} {ablation} (float64): in-group max rel. error {in_group.max():.1e} over {len(H)} elements; "
        f"random SO(3) rotations {outside.mean():.1e} (mean)"
    )
    assert in_group.max() <= 1e-8, in_group.max()
    assert outside.min() > 1e-4  # the check can fail: rotations outside H are not symmetries


def test_no_equivariant_unet_is_a_plain_unet_without_symmetry():
    policy = make("isp_so2", **ABLATIONS["no_equivariant_unet"]).eval()
    assert policy.symmetry_group().shape == (1, 3, 3)
    assert policy.unet.input_dim == 10 and not hasattr(policy, "decoder")
    errors = relative_errors(policy, make("isp_so2").symmetry_group()[1:], torch.Generator().manual_seed(4))
    print(f"\nisp_so2 no_equivariant_unet: C8 rel. errors min {errors.min():.1e}")
    assert errors.min() > 1e-4


@pytest.mark.parametrize("name", ["isp_so2", "isp_so3"])
def test_delta_variant_is_invariant_and_its_actions_rotate_with_the_world(name):
    policy = make(name, **ABLATIONS["delta"]).eval()
    c = policy.config
    assert policy.symmetry_group().shape == (1, 3, 3)
    generator = torch.Generator().manual_seed(5)
    obs, action = world_obs(c, 2, generator), world_action(c, 2, generator)
    assert_image_matters(policy, policy.normalize_obs(obs), generator)
    rotations = [random_rotations(1, generator)[0], rotation_about_z(torch.tensor(0.7, dtype=torch.float64))]

    def relative(a, b):
        return ((a - b).norm() / b.norm()).item()

    def gripper_frame(o, a):
        o = policy.normalize_obs(o)
        return policy.action_to_model(o, policy.normalize_action(a))

    target = gripper_frame(obs, action)
    back = policy.unnormalize_action(policy.action_from_model(policy.normalize_obs(obs), target))
    assert relative(back, action) < 1e-14
    noisy = torch.randn(2, c.horizon, 10, generator=generator, dtype=torch.float64)
    k = torch.tensor([5, 60])
    with torch.no_grad():
        eps = policy.denoise(policy.normalize_obs(obs), noisy, k)
    predicted = policy.predict_action(obs, generator=torch.Generator().manual_seed(6))
    for g in rotations:
        moved_obs, moved_action = rotate_observation(obs, g, CENTER), rotate_action(action, g, CENTER)
        assert relative(gripper_frame(moved_obs, moved_action), target) < 1e-12
        with torch.no_grad():
            moved_eps = policy.denoise(policy.normalize_obs(moved_obs), noisy, k)
        moved = policy.predict_action(moved_obs, generator=torch.Generator().manual_seed(6))
        errors = relative(moved_eps, eps), relative(moved, rotate_action(predicted, g, CENTER))
        print(
            f"\n{name} delta, g = {g.flatten()[:3].tolist()}...: prediction {errors[0]:.1e}, world actions {errors[1]:.1e}"
        )
        assert max(errors) < 1e-10
    # negative control: the absolute policy's prediction does change when the world rotates
    absolute = make(name).eval()
    g = rotations[0]
    with torch.no_grad():
        a = absolute.denoise(absolute.normalize_obs(obs), noisy, k)
        b = absolute.denoise(absolute.normalize_obs(rotate_observation(obs, g, CENTER)), noisy, k)
    assert relative(b, a) > 1e-3


def test_plain_resnet_sphere_encoder_loses_the_roll_invariance():
    """Proposition 2: encoder(rot90(I, k), R Rz(k 90 deg)) = encoder(I, R); exact for the C8 CNN only."""
    generator = torch.Generator().manual_seed(7)
    torch.manual_seed(0)
    c8 = ImageToSphereEncoder((3, 44, 44), (2, 2, 2, 2, 2), 8, 4, 3).double()
    torch.manual_seed(0)
    plain = ResNetSphereEncoder((3, 44, 44), 8, 8, 4, 3, 0.2).double()
    images = torch.rand(2, 3, 44, 44, generator=generator, dtype=torch.float64)
    R = random_rotations(2, generator)
    turned = torch.rot90(images, 1, (-2, -1)), R @ rotation_about_z(torch.tensor(torch.pi / 2, dtype=torch.float64))
    errors = {}
    for label, encoder in (("c8", c8), ("resnet", plain)):
        base = encoder(images, R)
        errors[label] = ((encoder(*turned) - base).norm() / base.norm()).item()
    print(f"\nroll by 90 deg, rel. error: C8 encoder {errors['c8']:.1e}, plain ResNet {errors['resnet']:.1e}")
    assert errors["c8"] < 1e-10 and errors["resnet"] > 1e-3


def test_switch_validation_and_presets():
    with pytest.raises(ConfigError, match="image_encoder"):
        isp.make_policy("isp_so2", "tiny", image_encoder="vit")
    with pytest.raises(ConfigError, match="action_frame"):
        isp.make_policy("isp_so2", "tiny", action_frame="camera")
    with pytest.raises(ConfigError, match="rotation_correction"):
        isp.make_policy("isp_so2", "tiny", rotation_correction=False)
    default = IspSO3Config()
    assert (default.sphere, default.image_encoder, default.equivariant_unet) == (True, "c8", True)
    assert (default.rotation_correction, default.action_frame, default.is_equivariant) == (True, "world", True)
    for preset, overrides in ABLATIONS.items():
        for cls in (IspSO3Config, IspSO2Config):
            config = build_config(cls, preset)
            assert all(getattr(config, key) == value for key, value in overrides.items())
            assert config.lmax == default.lmax  # presets change the switches only


@pytest.mark.parametrize("ablation", ["no_equivariant_unet", "delta"])  # the others share ISP's sampling path
def test_sampling_copies_nothing_to_the_device_per_step(ablation, generator):
    policy = make("isp_so2", torch.float32, **SWITCHES[ablation]).eval()
    obs = {k: v.float() for k, v in world_obs(policy.config, 1, generator).items()}
    assert count_transfers(policy, obs, 4, "ddim") == ["aten._to_copy.default"]  # the CPU-drawn noise, once
