"""ISP ablation switches: each builds, trains and predicts; equivariance kept or lost as designed."""

import pytest
import torch

import isp
from isp.geometry.actions import rotate_action, rotate_observation
from isp.geometry.normalization import PositionNormalizer
from isp.geometry.rotations import matrix_to_quat, random_rotations

SWITCHES = {
    "no_sphere": {"sphere": False},
    "plain_encoder": {"equivariant_encoder": False},
    "no_equi_unet": {"equivariant_unet": False},
    "no_correction": {"rotation_correction": False},
}
# which ablations keep the exact C8 equivariance of the denoiser
EQUIVARIANT = {"no_sphere": True, "plain_encoder": True, "no_equi_unet": False, "no_correction": False}
CENTER = torch.tensor([0.0, 0.0, 0.8])


def make_obs(B, T, generator, size, dtype=torch.float32):
    return {
        "image": torch.rand(B, T, 3, size, size, generator=generator, dtype=torch.float64).to(dtype),
        "eef_pos": (torch.randn(B, T, 3, generator=generator, dtype=torch.float64) * 0.1 + CENTER).to(dtype),
        "eef_quat": matrix_to_quat(random_rotations(B * T, generator)).reshape(B, T, 4).to(dtype),
        "gripper_qpos": (torch.rand(B, T, 2, generator=generator, dtype=torch.float64) * 0.04).to(dtype),
    }


def make_action(B, H, generator):
    rot = random_rotations(B * H, generator).float().reshape(B, H, 3, 3)
    pos = torch.randn(B, H, 3, generator=generator) * 0.1 + CENTER
    return torch.cat([pos, rot[..., 0], rot[..., 1], torch.rand(B, H, 1, generator=generator)], -1)


def tiny(name="isp_so2_ablation", **switches):
    # seed 1: with seed 0 the tiny C8 CNN (one field per stage) starts dead (all-zero output)
    torch.manual_seed(1)
    policy = isp.make_policy(name, "tiny", **switches)
    policy.set_normalizer(PositionNormalizer(tuple(CENTER.tolist()), 0.3))
    return policy


def test_all_switches_on_is_isp(generator):
    torch.manual_seed(1)
    reference = isp.make_policy("isp_so2", "tiny").eval()
    ablation = isp.make_policy("isp_so2_ablation", "tiny").eval()
    ablation.load_state_dict(reference.state_dict())
    obs = make_obs(2, 1, generator, 48)
    a = reference.predict_action(obs, generator=torch.Generator().manual_seed(0))
    assert torch.equal(a, ablation.predict_action(obs, generator=torch.Generator().manual_seed(0)))


@pytest.mark.parametrize("ablation", sorted(SWITCHES))
def test_ablation_trains_and_predicts(ablation, generator, tmp_path):
    policy = tiny(**SWITCHES[ablation])
    c = policy.config
    batch = {"obs": make_obs(4, c.n_obs_steps, generator, 48), "action": make_action(4, c.horizon, generator)}

    def loss():
        torch.manual_seed(42)  # the same noise and steps every time: a fixed regression problem
        return policy.compute_loss(batch)

    with torch.no_grad():
        before = loss().item()
    optimiser = torch.optim.AdamW(policy.parameters(), lr=3e-3)
    for _ in range(30):
        optimiser.zero_grad()
        loss().backward()
        optimiser.step()
    with torch.no_grad():
        after = loss().item()
    print(f"{ablation}: loss {before:.4f} -> {after:.4f}")
    assert after < 0.7 * before
    policy.eval()
    action = policy.predict_action(batch["obs"], generator=torch.Generator().manual_seed(0))
    assert action.shape == (4, c.n_action_steps, 10) and torch.isfinite(action).all()
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = isp.load_policy(tmp_path / "ckpt")
    assert torch.equal(loaded.predict_action(batch["obs"], generator=torch.Generator().manual_seed(0)), action)


@pytest.mark.parametrize("ablation", sorted(SWITCHES))
def test_ablation_equivariance(ablation, generator):
    """C8 equivariance of denoise (float64): exact for the ablations that keep it, broken for the others."""
    policy = tiny(**SWITCHES[ablation]).double().eval()
    obs = make_obs(2, 1, generator, 44, torch.float64)
    obs["eef_pos"] = obs["eef_pos"] - CENTER.double()  # denoise takes normalised obs: rotate about 0
    noisy = torch.randn(2, policy.config.horizon, 10, generator=generator, dtype=torch.float64)
    k = torch.tensor([3, 77])
    out = policy.denoise(obs, noisy, k)
    other = dict(obs, image=torch.rand(obs["image"].shape, generator=generator, dtype=torch.float64))
    assert not torch.allclose(policy.denoise(other, noisy, k), out)  # the image reaches the output
    errors = []
    for g in policy.symmetry_group()[1:]:
        moved = policy.denoise(rotate_observation(obs, g), rotate_action(noisy, g), k)
        errors.append(((moved - rotate_action(out, g)).norm() / out.norm()).item())
    print(f"{ablation}: C8 relative errors max {max(errors):.1e}")
    if EQUIVARIANT[ablation]:
        assert max(errors) <= 1e-8
    else:
        assert max(errors) > 1e-4


def test_so3_ablation_builds():
    policy = tiny("isp_so3_ablation", sphere=False, equivariant_encoder=False)
    assert policy.symmetry_group().shape == (60, 3, 3)
    assert policy.config.n_obs_steps == 2
