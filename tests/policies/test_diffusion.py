import dataclasses
import json

import pytest
import torch
from diffusers.schedulers import scheduling_ddpm
from torch import nn
from transfer_log import count_transfers

from isp.errors import ConfigError
from isp.geometry.normalization import PositionNormalizer
from isp.geometry.rotations import matrix_to_quat, random_rotations, rot6d_to_matrix
from isp.nn.unet1d import ConditionalUnet1D
from isp.policies.config import build_config, config_from_dict
from isp.policies.diffusion_base import DiffusionConfig, DiffusionPolicyBase, make_scheduler
from isp.policies.ema import EMA


@dataclasses.dataclass
class ToyConfig(DiffusionConfig):
    """A small diffusion policy for testing the shared machinery."""

    n_obs_steps: int = 2
    horizon: int = 8
    n_action_steps: int = 4
    image_shape: tuple[int, int, int] = (3, 8, 8)


class ToyPolicy(DiffusionPolicyBase):
    """Flattened proprio + mean image colour -> MLP condition -> a small U-Net."""

    name = "toy_diffusion"
    config_class = ToyConfig

    def __init__(self, config: ToyConfig):
        super().__init__(config)
        T = config.n_obs_steps
        self.encoder = nn.Sequential(nn.Linear(T * 12, 16), nn.Mish())
        self.unet = ConditionalUnet1D(10, global_cond_dim=16, down_dims=(16, 32), step_embed_dim=16)

    def encode_obs(self, obs):
        feats = torch.cat([obs["eef_pos"], obs["eef_quat"], obs["gripper_qpos"], obs["image"].mean((-1, -2))], -1)
        return self.encoder(feats.flatten(1))

    def denoise_with_cond(self, cond, noisy_action, timestep):
        return self.unet(noisy_action, timestep, cond)


class ScriptedPolicy(DiffusionPolicyBase):
    """eps = a fixed smooth function of (x, k): makes the sampler loop checkable against diffusers."""

    name = "scripted_diffusion"
    config_class = ToyConfig

    def encode_obs(self, obs):
        return obs["eef_pos"][:, -1]  # (B, 3)

    def denoise_with_cond(self, cond, noisy_action, timestep):
        return torch.tanh(0.7 * noisy_action + timestep[:, None, None] / 50.0 + cond.sum(-1)[:, None, None])


def make_obs(B, config, generator, size=10):
    T = config.n_obs_steps
    return {
        "image": torch.randint(0, 256, (B, T, 3, size, size), generator=generator, dtype=torch.uint8),
        "eef_pos": torch.randn(B, T, 3, generator=generator) * 0.1 + torch.tensor([0.0, 0.0, 0.8]),
        "eef_quat": matrix_to_quat(random_rotations(B * T, generator).float()).reshape(B, T, 4),
        "gripper_qpos": torch.rand(B, T, 2, generator=generator) * 0.04,
    }


def make_action(B, config, generator):
    rot = random_rotations(B * config.horizon, generator).float().reshape(B, config.horizon, 3, 3)
    pos = torch.randn(B, config.horizon, 3, generator=generator) * 0.1 + torch.tensor([0.0, 0.0, 0.8])
    grip = torch.rand(B, config.horizon, 1, generator=generator) * 2 - 1
    return torch.cat([pos, rot[..., 0], rot[..., 1], grip], -1)


def test_config_defaults_and_validation():
    config = ToyConfig()
    assert (config.num_train_timesteps, config.beta_schedule, config.prediction_type) == (
        100,
        "squaredcos_cap_v2",
        "epsilon",
    )
    assert config.clip_sample and config.sampler == "ddim" and config.inference_steps == 16
    assert build_config(ToyConfig, sampler="ddpm").inference_steps == 100
    with pytest.raises(ConfigError, match="sampler"):
        build_config(ToyConfig, sampler="euler")
    with pytest.raises(ConfigError, match="prediction_type"):
        build_config(ToyConfig, prediction_type="v_prediction")
    assert build_config(ToyConfig, prediction_type="sample").prediction_type == "sample"
    with pytest.raises(ConfigError, match="num_inference_steps"):
        build_config(ToyConfig, num_inference_steps=101)


@pytest.mark.parametrize("prediction", ["epsilon", "sample"])
@pytest.mark.parametrize("sampler,steps", [("ddim", 16), ("ddpm", 100), ("ddim", 10), ("ddpm", 20)])
def test_sampler_loop_matches_diffusers_step(sampler, steps, prediction, generator, monkeypatch):
    """Our precomputed loop == diffusers' scheduler.step, step by step, with the same noise (float64)."""
    config = build_config(ToyConfig, sampler=sampler, num_inference_steps=steps, prediction_type=prediction)
    policy = ScriptedPolicy(config).double().eval()
    obs = policy.normalize_obs(make_obs(3, config, generator))
    seed = 1234
    ours = policy.sample(obs, generator=torch.Generator().manual_seed(seed))

    z = torch.randn(
        (steps + 1, 3, config.horizon, 10), generator=torch.Generator().manual_seed(seed), dtype=torch.float64
    )
    draws = iter(z[1:])
    monkeypatch.setattr(scheduling_ddpm, "randn_tensor", lambda *args, **kwargs: next(draws))
    scheduler = make_scheduler(config)
    scheduler.set_timesteps(steps)
    # diffusers does its scalar arithmetic in float32; lift it to float64 to compare tightly
    scheduler.alphas_cumprod = scheduler.alphas_cumprod.double()
    scheduler.one = scheduler.final_alpha_cumprod = torch.tensor(1.0, dtype=torch.float64)
    x = z[0]
    cond = policy.encode_obs(obs)
    for t in scheduler.timesteps:
        eps = policy.denoise_with_cond(cond, x, t.expand(3))
        x = scheduler.step(eps, t, x).prev_sample
        if sampler == "ddpm" and t == 0:
            next(draws)  # diffusers adds no noise at t = 0; our loop draws (and multiplies by 0) one
    torch.testing.assert_close(ours, x, rtol=1e-10, atol=1e-10)


def fit_toy(policy, batch, steps: int) -> tuple[float, float]:
    """The loss over 16 fixed draws of noise and step per sample (a low-variance estimate) before and
    after ``steps`` Adam steps on ``batch`` with fresh draws."""
    big = {
        "obs": {k: v.repeat(16, *[1] * (v.ndim - 1)) for k, v in batch["obs"].items()},
        "action": batch["action"].repeat(16, 1, 1),
    }

    def loss_at_fixed_noise() -> float:
        torch.manual_seed(42)
        with torch.no_grad():
            return policy.compute_loss(big).item()

    before = loss_at_fixed_noise()
    optimiser = torch.optim.Adam(policy.parameters(), lr=3e-3)
    for _ in range(steps):
        optimiser.zero_grad()
        policy.compute_loss(batch).backward()
        optimiser.step()
    return before, loss_at_fixed_noise()


def test_training_lowers_the_loss_and_predict_action(generator):
    torch.manual_seed(0)
    config = ToyConfig()
    policy = ToyPolicy(config)
    policy.set_normalizer(PositionNormalizer((0.0, 0.0, 0.8), 0.3))
    batch = {"obs": make_obs(8, config, generator), "action": make_action(8, config, generator)}

    before, after = fit_toy(policy, batch, steps=80)
    assert after < 0.85 * before, (before, after)

    policy.eval()
    obs = batch["obs"]
    for sampler, steps in [("ddim", 16), ("ddpm", 100)]:
        policy.set_sampler(sampler)
        assert policy.sampling_tables(torch.device("cpu"), torch.float32)[0].shape == (steps,)
        action = policy.predict_action(obs, generator=torch.Generator().manual_seed(3))
        assert action.shape == (8, config.n_action_steps, 10) and torch.isfinite(action).all()
        rot = rot6d_to_matrix(action[..., 3:9])
        torch.testing.assert_close(action[..., 3:6], rot[..., 0])
        torch.testing.assert_close(action[..., 6:9], rot[..., 1])
        again = policy.predict_action(obs, generator=torch.Generator().manual_seed(3))
        assert torch.equal(action, again)
        other = policy.predict_action(obs, generator=torch.Generator().manual_seed(4))
        assert not torch.allclose(action, other)
    # alignment: the executed actions are steps T-1 .. T-1+n_action_steps-1 of the chunk
    chunk = policy.unnormalize_action(policy.sample(policy.normalize_obs(obs), torch.Generator().manual_seed(3)))
    T = config.n_obs_steps
    action = policy.predict_action(obs, generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(action[..., :3], chunk[:, T - 1 : T - 1 + config.n_action_steps, :3])
    torch.testing.assert_close(action[..., 9], chunk[:, T - 1 : T - 1 + config.n_action_steps, 9])


def test_denoise_is_encode_then_denoise_with_cond(generator):
    torch.manual_seed(0)
    config = ToyConfig()
    policy = ToyPolicy(config).eval()
    obs = make_obs(2, config, generator)
    noisy = torch.randn(2, config.horizon, 10, generator=generator)
    k = torch.tensor([5, 60])
    expected = policy.denoise_with_cond(policy.encode_obs(policy.check_obs(obs)), noisy, k)
    torch.testing.assert_close(policy.denoise(obs, noisy, k), expected)
    with pytest.raises(ValueError, match=r"noisy_action: expected shape \(B, 8, 10\)"):
        policy.denoise(obs, noisy[:, :4], k)


def test_set_sampler_survives_save_and_load(tmp_path, generator, monkeypatch):
    from isp.policies import base

    monkeypatch.setitem(base._REGISTRY, ToyPolicy.name, ToyPolicy)
    monkeypatch.setitem(base._POLICY_MODULES, ToyPolicy.name, __name__)
    torch.manual_seed(0)
    policy = ToyPolicy(ToyConfig()).eval()
    policy.set_sampler("ddpm", 20)
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = base.load_policy(tmp_path / "ckpt")
    assert loaded.config.sampler == "ddpm" and loaded.sampling_tables(torch.device("cpu"), torch.float32)[0].shape == (
        20,
    )
    obs = make_obs(2, policy.config, generator)
    a = policy.predict_action(obs, generator=torch.Generator().manual_seed(0))
    b = loaded.predict_action(obs, generator=torch.Generator().manual_seed(0))
    assert torch.equal(a, b)


def test_ema_matches_hand_computation():
    model = nn.Linear(2, 1, bias=False)
    model.register_buffer("stat", torch.zeros(1))
    with torch.no_grad():
        model.weight.fill_(1.0)
    ema = EMA(model, power=0.75, max_decay=0.9999)
    expected = torch.ones(1, 2)
    for n, value in enumerate([2.0, 4.0, -1.0, 3.0], start=1):
        with torch.no_grad():
            model.weight.fill_(value)
            model.stat.fill_(n)
        k = n - 1
        decay = 0.0 if k == 0 else 1 - (1 + k) ** -0.75
        assert ema.update(model) == pytest.approx(decay, abs=1e-15)
        expected = decay * expected + (1 - decay) * value
        torch.testing.assert_close(ema.module.weight, expected)
        assert ema.module.stat.item() == n
    assert ema.decay(10**9) == 0.9999 and ema.decay(1) == 0.0
    assert not ema.module.weight.requires_grad

    state = ema.state_dict()
    assert state["ema_step"].item() == 4
    other = EMA(nn.Linear(2, 1, bias=False).requires_grad_(True))
    other.module.register_buffer("stat", torch.zeros(1))
    other.load_state_dict(state)
    assert other.step == 4
    torch.testing.assert_close(other.module.weight, expected)
    target = nn.Linear(2, 1, bias=False)
    target.register_buffer("stat", torch.zeros(1))
    ema.copy_to(target)
    torch.testing.assert_close(target.weight, expected)


def test_ema_of_a_policy_copies_the_normalizer(generator):
    torch.manual_seed(0)
    policy = ToyPolicy(ToyConfig())
    ema = EMA(policy)
    policy.set_normalizer(PositionNormalizer((0.1, 0.2, 0.9), 0.5))
    ema.update(policy)
    assert ema.module.normalizer == policy.normalizer
    obs = make_obs(2, policy.config, generator)
    policy.eval()
    a = policy.predict_action(obs, generator=torch.Generator().manual_seed(0))
    b = ema.module.predict_action(obs, generator=torch.Generator().manual_seed(0))
    assert torch.equal(a, b)  # the first update copies the weights (decay 0)


def test_construction_keeps_the_config():
    config = build_config(ToyConfig)
    assert ToyPolicy(config).config == config  # num_inference_steps stays None (= 16 for DDIM)


class CopyingPolicy(ToyPolicy):
    """Negative control: builds a host tensor and moves it to the device at every step."""

    def denoise_with_cond(self, cond, noisy_action, timestep):
        return super().denoise_with_cond(cond, noisy_action, timestep) * torch.tensor(1.0).to(noisy_action.device)


@pytest.mark.parametrize(
    "objective,sampler,steps,calls",
    [
        ("diffusion", "ddim", 8, 8),
        ("diffusion", "ddpm", 10, 10),
        ("flow_matching", "euler", 4, 4),
        ("flow_matching", "midpoint", 3, 6),
    ],
)
def test_no_host_to_device_copies_inside_the_loop(objective, sampler, steps, calls, generator):
    torch.manual_seed(0)
    config = ToyConfig(objective=objective)
    obs = make_obs(2, config, generator)
    assert count_transfers(ToyPolicy(config).eval(), obs, steps, sampler) == [
        "aten._to_copy.default"
    ]  # the noise, once
    assert len(count_transfers(CopyingPolicy(config).eval(), obs, steps, sampler)) == calls + 1  # one per network call


def test_eef_offset_frame_subtracts_the_current_pose_and_commutes_with_world_rotations(generator):
    """The chunk minus (p_x, R_x e0, R_x e1, 0): an exact round trip, and g (a - pose) = g a - g pose,
    so an H-equivariant denoiser of the offsets is an H-equivariant policy."""
    from isp.geometry.actions import rotate_action, rotate_observation
    from isp.geometry.rotations import quat_to_matrix

    policy = ToyPolicy(ToyConfig(action_frame="eef_offset")).double()
    obs = {k: v.double() if v.is_floating_point() else v for k, v in make_obs(3, policy.config, generator).items()}
    action = make_action(3, policy.config, generator).double()
    model = policy.action_to_model(obs, action)
    R_x = quat_to_matrix(obs["eef_quat"][:, -1:])
    assert torch.allclose(model[..., :3], action[..., :3] - obs["eef_pos"][:, -1:], atol=1e-15)
    assert torch.allclose(model[..., 3:6], action[..., 3:6] - R_x[..., :, 0], atol=1e-15)
    assert torch.allclose(model[..., 6:9], action[..., 6:9] - R_x[..., :, 1], atol=1e-15)
    assert torch.equal(model[..., 9:], action[..., 9:])
    assert torch.allclose(policy.action_from_model(obs, model), action, atol=1e-15)
    g = random_rotations(1, generator).double().view(1, 1, 3, 3)
    moved = policy.action_to_model(rotate_observation(obs, g), rotate_action(action, g))
    assert torch.allclose(moved, rotate_action(model, g), atol=1e-13)


def test_the_equivariant_clip_commutes_with_rotations_where_a_box_clamp_does_not(generator):
    """clip_action_norms(g a) = g clip_action_norms(a) for chunks far outside [-1, 1], leaves a chunk inside
    the box unchanged, and a box clamp fails the same check (so the check can fail)."""
    from isp.geometry.actions import clip_action_norms, rotate_action

    a = 3 * torch.randn(4, 16, 10, generator=generator, dtype=torch.float64)
    g = random_rotations(4, generator).double().view(4, 1, 3, 3)
    clipped = clip_action_norms(a)
    torch.testing.assert_close(clip_action_norms(rotate_action(a, g)), rotate_action(clipped, g), rtol=0, atol=1e-12)
    assert clipped[..., :9].unflatten(-1, (3, 3)).norm(dim=-1).max() <= 3**0.5 + 1e-12
    assert clipped[..., 9].abs().max() <= 1 and torch.equal(clipped[..., 9], a[..., 9].clamp(-1, 1))
    for dtype in (torch.float64, torch.float32):  # inside the box: bit for bit unchanged
        inside = 2 * torch.rand(4, 16, 10, generator=generator, dtype=dtype) - 1
        assert torch.equal(clip_action_norms(inside), inside)
    box = (rotate_action(a, g).clamp(-1, 1) - rotate_action(a.clamp(-1, 1), g)).abs().max()
    assert box > 0.1, box


# ----- flow matching ---------------------------------------------------------------------------
def test_flow_matching_config_and_validation():
    assert (ToyConfig().objective, ToyConfig().flow_integrator) == ("diffusion", "euler")
    flow = build_config(ToyConfig, objective="flow_matching")
    assert flow.sampling_method == "euler" and flow.inference_steps == 16
    assert build_config(ToyConfig, objective="flow_matching", flow_integrator="midpoint").sampling_method == "midpoint"
    assert (
        build_config(ToyConfig, objective="flow_matching", num_inference_steps=250).inference_steps == 250
    )  # no K bound
    with pytest.raises(ConfigError, match=r"config key 'objective': 'score' is not one of diffusion, flow_matching"):
        build_config(ToyConfig, objective="score")
    with pytest.raises(ConfigError, match=r"config key 'flow_integrator': 'rk4' is not one of euler, midpoint"):
        build_config(ToyConfig, objective="flow_matching", flow_integrator="rk4")
    with pytest.raises(ConfigError, match="num_inference_steps must be >= 1"):
        build_config(ToyConfig, objective="flow_matching", num_inference_steps=0)


def test_set_sampler_takes_the_objectives_own_samplers():
    flow = ToyPolicy(ToyConfig(objective="flow_matching"))
    flow.set_sampler("midpoint", 3)
    assert (flow.config.flow_integrator, flow.config.inference_steps, flow.config.sampler) == ("midpoint", 3, "ddim")
    for name in ("ddim", "ddpm"):
        with pytest.raises(
            ConfigError, match=rf"set_sampler\('{name}'\): .*'flow_matching' samples with one of euler, midpoint"
        ):
            flow.set_sampler(name, 8)
    with pytest.raises(ValueError, match="no diffusion schedule"):
        flow.sampling_tables(torch.device("cpu"), torch.float32)
    with pytest.raises(ConfigError, match=r"set_sampler\('euler'\): .*'diffusion' samples with one of ddim, ddpm"):
        ToyPolicy(ToyConfig()).set_sampler("euler", 4)


def test_one_euler_step_is_the_noise_plus_the_velocity_at_zero(generator):
    """x(1) = x0 + v(x0, 0) bit for bit without the clip; clip(x0 + v(x0, 0)) with it."""
    torch.manual_seed(0)
    for clip in (False, True):
        policy = ToyPolicy(ToyConfig(objective="flow_matching", clip_sample=clip)).eval()
        policy.set_sampler("euler", 1)
        obs = policy.normalize_obs(make_obs(3, policy.config, generator))
        z = 2 * torch.randn(2, 3, policy.config.horizon, 10, generator=generator)
        with torch.no_grad():
            v = policy.denoise_with_cond(policy.encode_obs(obs), z[0], torch.zeros(3))
        x = policy.sample(obs, noise=z)
        if clip:
            torch.testing.assert_close(x, policy.clip_prediction(z[0] + v), rtol=0, atol=1e-6)
            assert not torch.allclose(x, z[0] + v)  # the clip acted
        else:
            assert torch.equal(x, z[0] + v)


def test_flow_integrators_converge_at_their_order(generator):
    """On a smooth velocity field (float64, no clip) the error against a 512-step midpoint solution
    halves per doubling of the steps with Euler (first order) and quarters with midpoint (second)."""
    config = build_config(ToyConfig, objective="flow_matching", clip_sample=False)
    policy = ScriptedPolicy(config).double().eval()
    obs = policy.normalize_obs(make_obs(3, config, generator))
    z = torch.randn(1, 3, config.horizon, 10, generator=generator, dtype=torch.float64)

    def solve(integrator: str, steps: int) -> torch.Tensor:
        policy.set_sampler(integrator, steps)
        return policy.sample(obs, noise=z.expand(steps + 1, -1, -1, -1))

    reference = solve("midpoint", 512)
    for integrator, order in (("euler", 1), ("midpoint", 2)):
        errors = [float((solve(integrator, n) - reference).abs().max()) for n in (8, 16, 32)]
        ratios = [a / b for a, b in zip(errors, errors[1:])]
        print(
            f"\n{integrator}: max errors at 8, 16, 32 steps {', '.join(f'{e:.1e}' for e in errors)}; "
            f"ratios {', '.join(f'{r:.2f}' for r in ratios)}"
        )
        assert all(0.8 * 2**order < r < 1.2 * 2**order for r in ratios), (integrator, errors)


def test_flow_matching_training_lowers_the_loss_and_predict_action(generator, tmp_path, monkeypatch):
    """The velocity loss falls on a tiny batch; predict_action is seeded, valid and survives save / load."""
    from isp.policies import base

    monkeypatch.setitem(base._REGISTRY, ToyPolicy.name, ToyPolicy)
    monkeypatch.setitem(base._POLICY_MODULES, ToyPolicy.name, __name__)
    torch.manual_seed(0)
    config = ToyConfig(objective="flow_matching")
    policy = ToyPolicy(config)
    policy.set_normalizer(PositionNormalizer((0.0, 0.0, 0.8), 0.3))
    batch = {"obs": make_obs(8, config, generator), "action": make_action(8, config, generator)}
    before, after = fit_toy(policy, batch, steps=120)
    print(f"\nflow matching loss at fixed noise: {before:.3f} -> {after:.3f}")
    assert after < 0.85 * before, (before, after)

    policy.eval()
    obs = batch["obs"]
    for integrator in ("euler", "midpoint"):
        policy.set_sampler(integrator, 4)
        action = policy.predict_action(obs, generator=torch.Generator().manual_seed(3))
        assert action.shape == (8, config.n_action_steps, 10) and torch.isfinite(action).all()
        rot = rot6d_to_matrix(action[..., 3:9])
        torch.testing.assert_close(action[..., 3:6], rot[..., 0])
        assert torch.equal(action, policy.predict_action(obs, generator=torch.Generator().manual_seed(3)))
        assert not torch.allclose(action, policy.predict_action(obs, generator=torch.Generator().manual_seed(4)))
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = base.load_policy(tmp_path / "ckpt")
    assert loaded.config == policy.config
    assert (loaded.config.objective, loaded.config.flow_integrator) == ("flow_matching", "midpoint")
    assert torch.equal(loaded.predict_action(obs, generator=torch.Generator().manual_seed(3)), action)


def test_a_checkpoint_config_without_the_objective_loads_as_diffusion(tmp_path, generator, monkeypatch):
    """A config written before flow matching existed (no ``objective`` / ``flow_integrator`` keys)
    reads as the diffusion policy it was, and predicts as before."""
    from isp.policies import base

    monkeypatch.setitem(base._REGISTRY, ToyPolicy.name, ToyPolicy)
    monkeypatch.setitem(base._POLICY_MODULES, ToyPolicy.name, __name__)
    old = {k: v for k, v in ToyConfig(sampler="ddpm").to_dict().items() if k not in ("objective", "flow_integrator")}
    assert config_from_dict(ToyConfig, old) == ToyConfig(sampler="ddpm")
    torch.manual_seed(0)
    policy = ToyPolicy(ToyConfig(num_inference_steps=5)).eval()
    policy.save_pretrained(tmp_path / "ckpt")
    path = tmp_path / "ckpt" / "config.json"
    payload = json.loads(path.read_text())
    del payload["config"]["objective"], payload["config"]["flow_integrator"]
    path.write_text(json.dumps(payload))
    loaded = base.load_policy(tmp_path / "ckpt")
    assert loaded.config.objective == "diffusion" and loaded.config == policy.config
    obs = make_obs(2, policy.config, generator)
    assert torch.equal(
        loaded.predict_action(obs, generator=torch.Generator().manual_seed(0)),
        policy.predict_action(obs, generator=torch.Generator().manual_seed(0)),
    )


def test_flow_matching_is_a_run_override(tmp_path):
    """``policy.objective=flow_matching`` (and the integrator) route through build_run_config as any
    policy key does (``isp train``, ``isp study``), and survive the run config's JSON round trip."""
    from isp.train.config import RunConfig, build_run_config

    config = build_run_config(
        "isp_so2",
        tmp_path / "d.hdf5",
        preset="cpu",
        overrides={"policy.objective": "flow_matching", "policy.flow_integrator": "midpoint"},
    )
    assert (config.policy_config.objective, config.policy_config.sampling_method) == ("flow_matching", "midpoint")
    assert config.policy_config.inference_steps == 8  # the cpu preset's steps
    assert RunConfig.from_dict(json.loads(config.to_json())).policy_config == config.policy_config
    with pytest.raises(ConfigError, match="config key 'objective'"):
        build_run_config("isp_so2", tmp_path / "d.hdf5", overrides={"policy.objective": "flow"})
