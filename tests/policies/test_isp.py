"""ISP-SO(3) / ISP-SO(2): whole-denoiser equivariance, API shapes, save/load, config."""

import dataclasses

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode
from transfer_log import count_transfers

import isp
from isp.errors import ConfigError
from isp.geometry.actions import rotate_action, rotate_observation
from isp.geometry.groups import cyclic_group_z, icosahedral_group, left_action_permutation
from isp.geometry.rotations import matrix_to_quat, random_rotations, rotation_about_z
from isp.policies.base import policy_class
from isp.policies.config import build_config


def make(name, **overrides):
    torch.manual_seed(0)
    return isp.make_policy(name, "tiny", **overrides)


def random_obs(config, B, generator, dtype=torch.float64):
    T = config.n_obs_steps
    return {
        "image": torch.rand(B, T, *config.image_shape, generator=generator, dtype=dtype),
        "eef_pos": 0.5 * torch.randn(B, T, 3, generator=generator, dtype=dtype),
        "eef_quat": matrix_to_quat(random_rotations(B * T, generator)).reshape(B, T, 4).to(dtype),
        "gripper_qpos": torch.randn(B, T, 2, generator=generator, dtype=dtype),
    }


def relative_errors(policy, rotations, generator):
    """max over the batch of |denoise(g O, g a, k) - g denoise(O, a, k)| / |g denoise(O, a, k)| per g."""
    config = policy.config
    obs = random_obs(config, 1, generator)
    action = torch.randn(1, config.horizon, 10, generator=generator, dtype=torch.float64)
    k = torch.tensor([37])
    n = len(rotations)
    with torch.no_grad():
        base = policy.denoise(obs, action, k)
        tiled = {key: value.expand(n, *value.shape[1:]) for key, value in obs.items()}
        g = rotations.view(n, 1, 3, 3)
        moved = policy.denoise(rotate_observation(tiled, g), rotate_action(action.expand(n, -1, -1), g), k.expand(n))
    expected = rotate_action(base.expand(n, -1, -1), g)
    return (moved - expected).flatten(1).norm(dim=1) / expected.flatten(1).norm(dim=1)


@pytest.mark.parametrize("name,group", [("isp_so3", "I60"), ("isp_so2", "C8")])
def test_whole_denoiser_is_exactly_H_equivariant(name, group):
    policy = make(name).double().eval()
    H = policy.symmetry_group()
    assert torch.allclose(H, icosahedral_group() if group == "I60" else cyclic_group_z(8))
    generator = torch.Generator().manual_seed(1)
    in_group = relative_errors(policy, H, generator)
    assert in_group.max() <= 1e-8, in_group.max()
    outside = relative_errors(policy, random_rotations(4, generator), generator)
    about_z = relative_errors(policy, rotation_about_z(torch.tensor([0.3, 1.1, 2.0, 2.9])), generator)
    print(
        f"\n{name} (tiny, float64): in-group max rel. error {in_group.max():.1e} over {len(H)} elements; "
        f"random SO(3) rotations {outside.mean():.1e} (mean, min {outside.min():.1e}); "
        f"random z rotations {about_z.mean():.1e} (mean, min {about_z.min():.1e})"
    )
    assert outside.min() > 1e-2 and about_z.min() > 1e-2  # not symmetries outside H (measured min 4.7e-2)


def test_encoder_runs_once_per_predict_action_and_actions_are_valid():
    policy = make("isp_so3").eval()
    policy.set_sampler("ddim", 3)
    calls, unet_batches = [], []
    policy.sphere_encoder.register_forward_hook(lambda *args: calls.append(1))
    policy.unet.register_forward_hook(lambda module, inputs, output: unet_batches.append(inputs[0].shape[0]))
    obs = random_obs(policy.config, 2, torch.Generator().manual_seed(2), torch.float32)
    obs["image"] = (obs["image"] * 255).to(torch.uint8)
    action = policy.predict_action(obs, generator=torch.Generator().manual_seed(3))
    assert action.shape == (2, policy.config.n_action_steps, 10)
    assert len(calls) == 1
    assert unet_batches == [2 * 60] * 3  # one U-Net call per step, all B |S| sequences at once
    c0, c1 = action[..., 3:6], action[..., 6:9]
    assert torch.allclose(c0.norm(dim=-1), torch.ones(2, 8), atol=1e-5)
    assert torch.allclose(c1.norm(dim=-1), torch.ones(2, 8), atol=1e-5)
    assert (c0 * c1).sum(-1).abs().max() < 1e-5


def test_loss_and_gradients():
    policy = make("isp_so2").train()
    generator = torch.Generator().manual_seed(4)
    obs = random_obs(policy.config, 3, generator, torch.float32)
    obs["image"] = torch.rand(3, 1, 3, 50, 50, generator=generator)  # larger images are cropped
    batch = {"obs": obs, "action": torch.randn(3, policy.config.horizon, 10, generator=generator)}
    loss = policy.compute_loss(batch)
    assert loss.ndim == 0 and torch.isfinite(loss)
    loss.backward()
    missing = [n for n, p in policy.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing, missing


def test_save_load_gives_identical_outputs(tmp_path):
    policy = make("isp_so3").eval()
    generator = torch.Generator().manual_seed(5)
    obs = random_obs(policy.config, 2, generator, torch.float32)
    action = torch.randn(2, policy.config.horizon, 10, generator=generator)
    k = torch.tensor([3, 90])
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = isp.load_policy(tmp_path / "ckpt", expected_policy="isp_so3")
    assert type(loaded) is type(policy) and loaded.config == policy.config
    with torch.no_grad():
        assert torch.equal(loaded.denoise(obs, action, k), policy.denoise(obs, action, k))
    # fixed constants are rebuilt, not stored
    assert not any("to_grid" in key or "wigner" in key for key in loaded.state_dict())


def test_configs_and_presets():
    so3 = isp.make_policy("isp_so3", "tiny").config
    so2 = isp.make_policy("isp_so2", "tiny").config
    assert (so3.group, so3.n_obs_steps, so2.group, so2.n_obs_steps) == ("I60", 2, "C8", 1)
    default = policy_class("isp_so3").config_class()
    assert (default.lmax, default.encoder_out_channels, default.sphere_channels) == (6, 1024, (64, 64, 128))
    assert (default.down_dims, default.kernel_size, default.step_embed_dim) == ((256, 512, 1024), 5, 128)
    light = build_config(policy_class("isp_so3").config_class, "light")
    changed = {f.name for f in dataclasses.fields(default) if getattr(light, f.name) != getattr(default, f.name)}
    assert changed == {"encoder_channels", "encoder_out_channels", "down_dims"}  # the paper's method, narrower
    with pytest.raises(ConfigError, match="group"):
        isp.make_policy("isp_so3", "tiny", group="D4")
    with pytest.raises(ConfigError, match="activation"):
        isp.make_policy("isp_so3", "tiny", activation="tanh")


@pytest.mark.parametrize("name", ["isp_so3", "isp_so2"])
def test_local_frame_skip_keeps_exact_equivariance_and_passes_the_action_through(name):
    policy = make(name, local_frame_skip=True).double().eval()
    generator = torch.Generator().manual_seed(8)
    errors = relative_errors(policy, policy.symmetry_group(), generator)
    assert errors.max() <= 1e-8, errors.max()
    # the lift is linear and exact: mean_s s (s^T v) = v for every vector of the noisy action
    vectors = torch.randn(2, 5, 3, 3, generator=generator, dtype=torch.float64)
    lifted = policy.local_frame_lift(torch.zeros(2, 5, 1, dtype=torch.float64), vectors)[..., 1:]
    back = torch.einsum("sij,...svj->...vi", policy.decoder.S, lifted.unflatten(-1, (3, 3))) / policy.n_elements
    assert torch.allclose(back, vectors, atol=1e-12)
    with pytest.raises(ConfigError, match="local_frame_skip"):
        make(name, local_frame_skip=True, equivariant_unet=False)


def test_last_image_only_history_keeps_exact_equivariance_and_encodes_one_image():
    """``image_history=False``: two proprioception steps, one image through the encoder; the older
    image has no influence, the older pose does."""
    policy = make("isp_so2", n_obs_steps=2, image_history=False).double().eval()
    generator = torch.Generator().manual_seed(9)
    errors = relative_errors(policy, policy.symmetry_group(), generator)
    assert errors.max() <= 1e-8, errors.max()
    batches = []
    policy.sphere_encoder.register_forward_hook(lambda module, inputs, output: batches.append(inputs[0].shape[0]))
    obs = random_obs(policy.config, 3, generator)
    action = torch.randn(3, policy.config.horizon, 10, generator=generator, dtype=torch.float64)
    k = torch.tensor([5, 50, 95])
    with torch.no_grad():
        base = policy.denoise(obs, action, k)
        old_image = dict(obs, image=obs["image"].clone())
        old_image["image"][:, 0] = torch.rand(3, *policy.config.image_shape, generator=generator, dtype=torch.float64)
        old_pose = dict(obs, eef_pos=obs["eef_pos"].clone())
        old_pose["eef_pos"][:, 0] += 0.1
        assert torch.equal(policy.denoise(old_image, action, k), base)
        assert (policy.denoise(old_pose, action, k) - base).abs().max() > 1e-6
    assert batches == [3, 3, 3]


@pytest.mark.parametrize("name", ["isp_so2", "isp_so3"])
def test_a_finer_encoder_map_keeps_exact_equivariance(name):
    policy = make(name, encoder_pools=2, image_shape=(3, 36, 36)).double().eval()
    assert policy.sphere_encoder.map_size == 6  # 3 pools: 2
    errors = relative_errors(policy, policy.symmetry_group(), torch.Generator().manual_seed(11))
    assert errors.max() <= 1e-8, errors.max()


@pytest.mark.parametrize("name", ["isp_so2", "isp_so3"])
def test_an_elu_encoder_keeps_exact_equivariance(name):
    policy = make(name, encoder_activation="elu").double().eval()
    signal = policy.sphere_encoder.sphere_signal(torch.rand(4, *policy.config.image_shape, dtype=torch.float64))
    assert (signal < 0).any()  # ELU, not ReLU: negative values pass
    errors = relative_errors(policy, policy.symmetry_group(), torch.Generator().manual_seed(12))
    assert errors.max() <= 1e-8, errors.max()
    with pytest.raises(ConfigError, match="encoder_activation"):
        make(name, encoder_activation="tanh")


def test_sampling_offsets_enlarge_S_and_keep_equivariance():
    policy = make("isp_so2", sampling_offsets=2).double().eval()
    assert policy.n_elements == 16
    errors = relative_errors(policy, policy.symmetry_group(), torch.Generator().manual_seed(6))
    assert errors.max() <= 1e-8


def test_sampling_copies_nothing_to_the_device_per_step():
    policy = make("isp_so3").eval()
    obs = random_obs(policy.config, 1, torch.Generator().manual_seed(7), torch.float32)
    assert count_transfers(policy, obs, 4, "ddim") == ["aten._to_copy.default"]  # the CPU-drawn noise, once


@pytest.mark.parametrize("name", ["isp_so3", "isp_so2"])
def test_sampling_is_exactly_H_equivariant_where_the_clip_acts(name, monkeypatch):
    """The whole sampler with its denoiser scaled by 40, so that ``clip_sample`` acts at every step:
    the chunk sampled from (g O, g z) is g times the one from (O, z) for every g in H. A box clamp
    (the ablations' and Diffusion Policy's clip) fails this, which the test checks too."""
    policy = make(name).double().eval()
    policy.set_sampler("ddim", 4)
    assert policy.config.clip_sample
    inner = policy.denoise_with_cond
    monkeypatch.setattr(policy, "denoise_with_cond", lambda cond, x, t: 40 * inner(cond, x, t))
    generator = torch.Generator().manual_seed(9)
    obs = random_obs(policy.config, 1, generator)
    H = policy.symmetry_group()
    n = len(H)
    z = torch.randn(5, 1, policy.config.horizon, 10, generator=generator, dtype=torch.float64)
    g = H.view(n, 1, 3, 3)

    def gap() -> float:
        base = policy.sample(obs, noise=z)
        tiled = {key: value.expand(n, *value.shape[1:]) for key, value in obs.items()}
        moved = policy.sample(rotate_observation(tiled, g), noise=rotate_action(z.expand(-1, n, -1, -1), g[None]))
        return float((moved - rotate_action(base.expand(n, -1, -1), g)).abs().max())

    assert float(policy.sample(obs, noise=z)[..., :9].abs().max()) > 1.5  # the clip acted
    assert gap() <= 1e-9
    monkeypatch.setattr(policy, "clip_prediction", lambda x0: x0.clamp(-1.0, 1.0))
    assert gap() > 1e-3


@pytest.mark.parametrize("integrator", ["euler", "midpoint"])
@pytest.mark.parametrize("name", ["isp_so3", "isp_so2"])
def test_flow_sampler_is_exactly_H_equivariant(name, integrator, monkeypatch):
    """Flow matching's whole sampler, noise to chunk in 3 steps, its velocity scaled by 40 so that
    ``clip_sample`` acts: the chunk sampled from (g O, g z) is g times the one from (O, z) for every g
    in H, to the denoiser test's 1e-8 (relative, float64), and clearly not for one rotation outside H
    (z by 0.3 rad for C8, a random rotation for I60)."""
    policy = make(name, objective="flow_matching").double().eval()
    policy.set_sampler(integrator, 3)
    inner = policy.denoise_with_cond
    monkeypatch.setattr(policy, "denoise_with_cond", lambda cond, x, t: 40 * inner(cond, x, t))
    generator = torch.Generator().manual_seed(10)
    obs = random_obs(policy.config, 1, generator)
    z = torch.randn(4, 1, policy.config.horizon, 10, generator=generator, dtype=torch.float64)
    H = policy.symmetry_group()
    outside = rotation_about_z(torch.tensor(0.3)) if name == "isp_so2" else random_rotations(1, generator)[0]
    g = torch.cat([H, outside[None]]).view(-1, 1, 3, 3)
    n = len(g)

    def errors() -> torch.Tensor:
        base = policy.sample(obs, noise=z)
        tiled = {key: value.expand(n, *value.shape[1:]) for key, value in obs.items()}
        moved = policy.sample(rotate_observation(tiled, g), noise=rotate_action(z.expand(-1, n, -1, -1), g[None]))
        expected = rotate_action(base.expand(n, -1, -1), g)
        return (moved - expected).flatten(1).norm(dim=1) / expected.flatten(1).norm(dim=1)

    error = errors()
    print(
        f"\n{name} flow sampler ({integrator}, 3 steps, float64): in-group max rel. error {error[:-1].max():.1e} "
        f"over {len(H)} elements; outside H {error[-1]:.1e}"
    )
    assert error[:-1].max() <= 1e-8, error[:-1].max()
    assert error[-1] > 1e-3, error[-1]
    clipped = policy.sample(obs, noise=z)
    monkeypatch.setattr(policy, "clip_prediction", lambda chunk: chunk)
    assert (policy.sample(obs, noise=z) - clipped).abs().max() > 0.1  # the clip acted


@pytest.mark.parametrize("name", ["isp_so3", "isp_so2"])
def test_eef_offset_frame_keeps_the_symmetry_group(name):
    """Predicting the chunk minus the current pose keeps H (the frame map commutes with g:
    tests/policies/test_diffusion.py), and the denoiser itself is unchanged."""
    policy = make(name, action_frame="eef_offset")
    assert policy.config.is_equivariant
    assert torch.equal(policy.symmetry_group(), make(name).symmetry_group())


def generated_order(H: torch.Tensor, generators: tuple[int, ...]) -> int:
    """The order of the subgroup of H (identity first) that the elements ``H[generators]`` generate."""
    product = left_action_permutation(H, H)  # H[a] @ H[i] == H[product[a, i]]
    reached, frontier = {0}, [0]
    while frontier:
        i = frontier.pop()
        for j in {int(product[a, i]) for a in generators} - reached:
            reached.add(j)
            frontier.append(j)
    return len(reached)


@pytest.mark.parametrize("preset", ["light", "cpu", "cpu_light"])
@pytest.mark.parametrize("name,generators", [("isp_so3", (1, 13)), ("isp_so2", (1,))], ids=["isp_so3", "isp_so2"])
def test_light_and_cpu_presets_are_exactly_H_equivariant(name, generators, preset):
    """The ``light`` preset (76 px, lmax 6, |S| = |H|), the ``cpu`` one (48 px, field norm, one
    step without the hand's position, lmax 6) and ``cpu_light`` (``cpu`` at lmax 4, half widths)
    at their own sizes, in float64, for elements that
    generate H (checked): exactness for them gives it for their products, i.e. all of H, at a
    thirtieth of the cost of all 60 elements of I60 (about 1 s each on 2 cores)."""
    torch.manual_seed(0)
    policy = isp.make_policy(name, preset).double().eval()
    H = policy.symmetry_group()
    assert generated_order(H, generators) == len(H)
    errors = relative_errors(policy, H[list(generators)], torch.Generator().manual_seed(12))
    assert errors.max() <= 1e-8, errors.max()


def training_flops_per_sample(name: str, preset: str | None, batch_size: int = 2) -> float:
    """FLOPs of one ``compute_loss`` and its backward at ``batch_size``, divided by it, at the
    preset's sizes; on the meta device, since FlopCounterMode counts from shapes alone."""
    torch.manual_seed(0)
    policy = isp.make_policy(name, preset).to("meta").train()
    generator = torch.Generator().manual_seed(13)
    obs = random_obs(policy.config, batch_size, generator, torch.float32)
    batch = {
        "obs": {key: value.to("meta") for key, value in obs.items()},
        "action": torch.randn(batch_size, policy.config.horizon, 10, device="meta"),
    }
    with FlopCounterMode(display=False) as counter:
        policy.compute_loss(batch).backward()
    return counter.get_total_flops() / batch_size


def test_light_preset_trains_with_at_most_a_third_of_the_paper_flops():
    """isp_so3 ``light`` against the paper's sizes (the config defaults), both at the paper's 76 px
    images (benchmarks/preset_flops.py prints the whole table)."""
    paper, light = (training_flops_per_sample("isp_so3", preset) for preset in (None, "light"))
    assert 3 * light <= paper, (paper / 1e9, light / 1e9)


def test_cpu_light_preset_cuts_the_cpu_flops_as_documented():
    """isp_so3 ``cpu_light`` against ``cpu``, the CPU study's light row against its full one: the
    docs/baselines.md's 3.14x at batch 2 and 2.88x at the study's batch 32 (FLOPs that do not grow with the
    batch spread over more samples there, and ``cpu`` has more of them)."""
    for batch_size, documented in ((2, 3.14), (32, 2.88)):
        full, light = (training_flops_per_sample("isp_so3", preset, batch_size) for preset in ("cpu", "cpu_light"))
        assert full / light >= documented - 0.01, (batch_size, full / 1e9, light / 1e9)
