"""Config parsing and checkpoint I/O of the policy base, on a small real policy defined here."""

import dataclasses
import json

import pytest
import torch
from torch import nn

from isp.errors import CheckpointError, ConfigError
from isp.geometry.normalization import PositionNormalizer
from isp.policies import base
from isp.policies.config import PolicyConfig, build_config, config_from_dict, parse_overrides, replace_config


@dataclasses.dataclass
class LinearConfig(PolicyConfig):
    presets = {"tiny": {"hidden": 4, "image_shape": (3, 8, 8)}}
    hidden: int = 16
    dropout: float = 0.0
    use_bias: bool = True
    note: str | None = None


@base.register_policy
class LinearPolicy(base.Policy):
    """Least-squares-style policy: a linear map from low-dim obs to the action chunk."""

    name = "test_linear"
    config_class = LinearConfig

    def __init__(self, config: LinearConfig):
        super().__init__(config)
        self.net = nn.Sequential(
            nn.Linear(9 * config.n_obs_steps, config.hidden), nn.Linear(config.hidden, 10 * config.horizon)
        )
        self.tied = self.net[0]  # a tied module: weights shared in the state dict

    def _features(self, obs):
        obs = self.normalize_obs(obs)
        return torch.cat([obs["eef_pos"], obs["eef_quat"], obs["gripper_qpos"]], -1).flatten(1)

    def compute_loss(self, batch):
        pred = self.net(self._features(batch["obs"])).view(-1, self.config.horizon, 10)
        return ((pred - self.normalize_action(batch["action"])) ** 2).mean()

    @torch.no_grad()
    def predict_action(self, obs):
        pred = self.net(self._features(obs)).view(-1, self.config.horizon, 10)
        T = self.config.n_obs_steps
        return self.unnormalize_action(pred)[:, T - 1 : T - 1 + self.config.n_action_steps]


def _obs(config, batch=2, size=None, generator=None):
    T = config.n_obs_steps
    C, H, W = config.image_shape
    H, W = size or (H, W)
    g = generator or torch.Generator().manual_seed(0)
    return {
        "image": torch.randint(0, 256, (batch, T, C, H, W), generator=g, dtype=torch.uint8),
        "eef_pos": torch.randn(batch, T, 3, generator=g),
        "eef_quat": torch.nn.functional.normalize(torch.randn(batch, T, 4, generator=g), dim=-1),
        "gripper_qpos": torch.randn(batch, T, 2, generator=g),
    }


def test_build_config_presets_and_overrides():
    config = build_config(LinearConfig, "tiny", hidden="7", use_bias="false", dropout="0.5", note="none")
    assert config.hidden == 7 and config.use_bias is False and config.dropout == 0.5 and config.note is None
    assert config.image_shape == (3, 8, 8)
    assert replace_config(config, horizon="8").horizon == 8
    assert config_from_dict(LinearConfig, json.loads(json.dumps(config.to_dict()))) == config


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"hiden": 3}, "unknown config key"),
        ({"hidden": "3.5"}, "integer"),
        ({"use_bias": "maybe"}, "true/false"),
        ({"image_shape": "3,8"}, "expected 3 values"),
        ({"n_action_steps": 20}, "n_action_steps"),
    ],
)
def test_config_errors_are_one_line(kwargs, match):
    with pytest.raises(ConfigError, match=match) as info:
        build_config(LinearConfig, None, **kwargs)
    assert "\n" not in str(info.value)


def test_unknown_preset_and_policy():
    with pytest.raises(ConfigError, match="unknown preset 'huge'"):
        build_config(LinearConfig, "huge")
    with pytest.raises(ConfigError, match="unknown policy 'nope'"):
        base.make_policy("nope")


def test_parse_overrides():
    assert parse_overrides(["a=1", "b.c = x"]) == {"a": "1", "b.c": "x"}
    with pytest.raises(ConfigError, match="key=value"):
        parse_overrides(["oops"])


def test_save_load_identical_outputs(tmp_path):
    torch.manual_seed(0)
    policy = base.make_policy("test_linear", preset="tiny").eval()
    policy.set_normalizer(PositionNormalizer((0.1, -0.2, 0.9), 0.25))
    obs = _obs(policy.config)
    expected = policy.predict_action(obs)
    policy.save_pretrained(tmp_path / "ckpt", metadata={"step": 3})
    loaded = base.load_policy(tmp_path / "ckpt")
    assert torch.equal(loaded.predict_action(obs), expected)
    assert loaded.normalizer.center == pytest.approx((0.1, -0.2, 0.9)) and loaded.normalizer.scale == 0.25
    assert base.read_checkpoint(tmp_path / "ckpt")["metadata"] == {"step": 3}
    # overwriting a checkpoint is atomic and leaves no temporary folders behind
    policy.save_pretrained(tmp_path / "ckpt")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt"]


def test_checkpoint_errors(tmp_path):
    policy = base.make_policy("test_linear", preset="tiny")
    with pytest.raises(CheckpointError, match="not a checkpoint directory"):
        base.load_policy(tmp_path / "missing")
    policy.save_pretrained(tmp_path / "ckpt")
    with pytest.raises(CheckpointError, match="expected 'isp_so3'"):
        base.load_policy(tmp_path / "ckpt", expected_policy="isp_so3")
    weights = tmp_path / "ckpt" / base.WEIGHTS_FILE
    weights.write_bytes(weights.read_bytes()[:50])
    with pytest.raises(CheckpointError, match="corrupted weights"):
        base.load_policy(tmp_path / "ckpt")
    (tmp_path / "ckpt" / base.CONFIG_FILE).write_text("{not json")
    with pytest.raises(CheckpointError, match="corrupted JSON"):
        base.load_policy(tmp_path / "ckpt")


def test_checkpoint_of_other_shape_is_refused(tmp_path):
    base.make_policy("test_linear", preset="tiny").save_pretrained(tmp_path / "a")
    payload = json.loads((tmp_path / "a" / base.CONFIG_FILE).read_text())
    payload["config"]["hidden"] = 5
    (tmp_path / "a" / base.CONFIG_FILE).write_text(json.dumps(payload))
    with pytest.raises(CheckpointError, match="shape"):
        base.load_policy(tmp_path / "a")


def test_check_obs_crops_and_validates():
    policy = base.make_policy("test_linear", preset="tiny")
    obs = _obs(policy.config, size=(12, 12))
    policy.eval()
    out = policy.check_obs(obs)
    assert out["image"].shape[-2:] == (8, 8) and out["image"].dtype == torch.float32
    assert torch.equal(out["image"], obs["image"][..., 2:10, 2:10].float() / 255)
    policy.train()
    torch.manual_seed(1)
    crops = policy.check_obs(obs)["image"]
    assert crops.shape[-2:] == (8, 8)
    bad = dict(obs, eef_pos=obs["eef_pos"][..., :2])
    with pytest.raises(ValueError, match="'eef_pos'"):
        policy.check_obs(bad)
    with pytest.raises(ValueError, match="'image'"):
        policy.check_obs(_obs(policy.config, size=(6, 6)))


def test_random_crop_is_one_window_per_sample():
    image = torch.arange(3 * 2 * 1 * 10 * 10, dtype=torch.float64).reshape(3, 2, 1, 10, 10)
    torch.manual_seed(0)
    crops = base.crop_images(image, (4, 4), random=True)
    for b in range(3):
        top, left = divmod(int(crops[b, 0, 0, 0, 0] - image[b, 0, 0, 0, 0]), 10)
        assert torch.equal(crops[b], image[b, :, :, top : top + 4, left : left + 4])


def test_normalisation_commutes_with_rotation_about_centre():
    from isp.geometry.actions import rotate_action, rotate_observation
    from isp.geometry.rotations import random_rotations

    policy = base.make_policy("test_linear", preset="tiny").double()
    policy.set_normalizer(PositionNormalizer((0.1, -0.2, 0.9), 0.25))
    g = random_rotations(1, torch.Generator().manual_seed(3))[0]
    obs = {k: v.double() if v.is_floating_point() else v for k, v in _obs(policy.config).items()}
    action = torch.randn(2, policy.config.horizon, 10, dtype=torch.float64)
    center = policy.normalizer_center
    lhs = policy.normalize_obs(rotate_observation(obs, g, center))["eef_pos"]
    rhs = rotate_observation(policy.normalize_obs(obs), g)["eef_pos"]
    assert torch.allclose(lhs, rhs, atol=1e-12)
    assert torch.allclose(
        policy.normalize_action(rotate_action(action, g, center)),
        rotate_action(policy.normalize_action(action), g),
        atol=1e-12,
    )
