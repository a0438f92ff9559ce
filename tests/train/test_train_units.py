"""Units of the training workflow: config routing, run-config round trip, state files, top-k, report."""

from __future__ import annotations

import dataclasses
import json
import os
import random
import re

import numpy as np
import pytest
import torch
import trainhelpers  # noqa: F401  (registers tiny_diffusion)

from isp.errors import CheckpointError, ConfigError, ISPError
from isp.policies.config import PolicyConfig
from isp.train.checkpoint_dirs import TopK
from isp.train.config import (
    RunConfig,
    TrainConfig,
    build_run_config,
    resolve_action_error_every,
    resolve_epochs,
    resolve_rollout_every,
    split_overrides,
)
from isp.train.metrics import METRICS_FILE, read_metrics, truncate_metrics
from isp.train.run_data import resolve_num_workers
from isp.train.state import load_state, rng_state, save_state, set_rng_state


@dataclasses.dataclass
class _ClashingConfig(PolicyConfig):
    lr: float = 0.5  # also a TrainConfig field


def test_overrides_are_routed_by_scope_and_plain_keys_must_be_unambiguous():
    routed = split_overrides(
        {"batch_size": "8", "policy.horizon": "4", "val_fraction": "0.1", "train.lr": "1"}, PolicyConfig
    )
    assert routed == {
        "policy": {"horizon": "4"},
        "data": {"val_fraction": "0.1"},
        "train": {"batch_size": "8", "lr": "1"},
    }
    with pytest.raises(ConfigError, match="ambiguous: use one of policy.lr, train.lr"):
        split_overrides({"lr": "1"}, _ClashingConfig)
    assert split_overrides({"policy.lr": "1"}, _ClashingConfig)["policy"] == {"lr": "1"}
    with pytest.raises(ConfigError, match="unknown scope 'model'"):
        split_overrides({"model.lr": "1"}, PolicyConfig)


def test_run_config_defaults_follow_the_paper_and_round_trip(tmp_path):
    config = build_run_config(
        "tiny_diffusion", tmp_path / "d.hdf5", n_demos=100, overrides={"policy.hidden": "16", "seed": "3"}
    )
    t = config.train
    assert (t.lr, t.betas, t.weight_decay, t.lr_scheduler, t.lr_warmup_steps, t.batch_size) == (
        1e-4,
        (0.95, 0.999),
        1e-6,
        "cosine",
        500,
        64,
    )
    assert (t.ema_power, t.ema_max_decay, t.n_eval_episodes) == (0.75, 0.9999, 50)
    assert resolve_epochs(t, 100) == 600 and resolve_epochs(t, 200) == 300
    assert resolve_rollout_every(t, 100) == 10 and resolve_rollout_every(TrainConfig(rollout_every=0), 100) == 0
    # the data pipeline takes the windows from the policy and the augmentation seed from train.seed
    assert (config.data.horizon, config.data.n_obs_steps, config.data.seed) == (config.policy_config.horizon, 2, 3)
    assert config.policy_config.hidden == 16 and config.data.n_demos == 100 and config.data.val_fraction == 0.02
    back = RunConfig.from_dict(json.loads(config.to_json()))
    assert back.differences(config) == [] and back.to_dict() == config.to_dict()
    other = dataclasses.replace(config, train=dataclasses.replace(t, lr=2e-4, num_workers=0))
    assert other.differences(config) == ["train.lr: 0.0002 != 0.0001"]  # num_workers is runtime-only


def test_train_config_rejects_bad_values():
    for kwargs, fragment in [
        ({"batch_size": 0}, "batch_size"),
        ({"lr": -1.0}, "lr"),
        ({"device": "tpu"}, "device"),
        ({"epochs": 0}, "epochs"),
        ({"action_error_every": -1}, "action_error_every must be >= 0 or None"),
        ({"action_error_windows": 0}, "action_error_windows must be >= 1"),
    ]:
        with pytest.raises(ConfigError, match=fragment):
            TrainConfig(**kwargs)


def test_default_loader_workers_leave_a_core_for_training():
    assert TrainConfig().num_workers is None
    assert [resolve_num_workers(None, cores) for cores in (1, 2, 3, 5, 64)] == [0, 1, 2, 4, 4]
    assert resolve_num_workers(0, cores=64) == 0 and resolve_num_workers(6, cores=2) == 6  # as given
    assert resolve_num_workers(None) == min(4, len(os.sched_getaffinity(0)) - 1)
    assert TrainConfig(num_workers=0).num_workers == 0
    with pytest.raises(ConfigError, match="train.num_workers must be >= 0"):
        TrainConfig(num_workers=-1)


def test_metrics_skip_a_torn_last_line_and_refuse_a_corrupt_one_before_it(tmp_path):
    records = [{"kind": "train", "step": s, "epoch": 0, "time": 0.1 * s, "train/loss": 1.0 / s} for s in (1, 2, 3)]
    lines = [json.dumps(r) for r in records]
    path = tmp_path / METRICS_FILE
    path.write_text("\n".join(lines) + "\n" + lines[0][:17])  # killed while writing a fourth record
    assert read_metrics(tmp_path) == records
    truncate_metrics(tmp_path, step=3, epoch=1)  # a resume drops the torn line
    assert path.read_text() == "".join(line + "\n" for line in lines)

    path.write_text("\n".join([lines[0], lines[1][:17], lines[2]]) + "\n")
    with pytest.raises(ISPError, match=re.escape(f"{path}: line 2 is not a JSON record")):
        read_metrics(tmp_path)
    with pytest.raises(ISPError, match="line 2"):  # a resume does not drop the record for good
        truncate_metrics(tmp_path, step=3, epoch=1)
    path.write_text(lines[0] + "\n\n{oops\n" + lines[2] + "\n")  # blank lines do not count as records
    with pytest.raises(ISPError, match="line 3 is not a JSON record"):
        read_metrics(tmp_path)


def test_action_error_period_follows_the_rollouts_then_the_validation(tmp_path):
    config = build_run_config(
        "tiny_diffusion", tmp_path / "d.hdf5", overrides={"action_error_every": "none", "train.val_every": "3"}
    )
    t = config.train
    assert (t.action_error_every, t.action_error_windows) == (None, 64)
    assert resolve_action_error_every(t, rollout_every=5) == 5  # at every evaluation
    assert resolve_action_error_every(t, rollout_every=0) == 3  # no rollouts: with the validation loss
    assert resolve_action_error_every(TrainConfig(val_every=0), rollout_every=0) == 0
    assert resolve_action_error_every(TrainConfig(action_error_every=2), rollout_every=5) == 2
    assert resolve_action_error_every(TrainConfig(action_error_every=0), rollout_every=5) == 0
    with pytest.raises(ConfigError, match="train.action_error_windows"):
        build_run_config("tiny_diffusion", tmp_path / "d.hdf5", overrides={"train.action_error_windows": "0"})


def test_training_state_round_trip_without_pickle(tmp_path):
    model = torch.nn.Linear(3, 2)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3, betas=(0.9, 0.99))
    model(torch.randn(4, 3)).sum().backward()
    opt.step()
    random.random()
    np.random.rand()
    state = {"optimizer": opt.state_dict(), "rng": [rng_state()], "step": 7, "names": ("a", "b"), "none": None}
    save_state(tmp_path, state)
    assert b"pickle" not in (tmp_path / "training_state.json").read_bytes()
    back = load_state(tmp_path)
    assert back["step"] == 7 and back["names"] == ("a", "b") and back["none"] is None
    assert back["optimizer"]["param_groups"][0]["betas"] == (0.9, 0.99)
    assert set(back["optimizer"]["state"]) == {0, 1}
    for key in ("exp_avg", "exp_avg_sq", "step"):
        assert torch.equal(back["optimizer"]["state"][0][key], opt.state_dict()["state"][0][key])
    expected = (torch.rand(3), np.random.rand(3), random.random())
    set_rng_state(back["rng"][0])
    got = (torch.rand(3), np.random.rand(3), random.random())
    assert torch.equal(expected[0], got[0]) and np.array_equal(expected[1], got[1]) and expected[2] == got[2]
    (tmp_path / "training_state.safetensors").write_bytes(b"\x00" * 10)
    with pytest.raises(CheckpointError, match="corrupted tensors file"):
        load_state(tmp_path)


def test_top_k_keeps_the_best_and_deletes_the_displaced(tmp_path):
    source = tmp_path / "latest"
    source.mkdir()
    (source / "model.safetensors").write_bytes(b"w")
    top = TopK(tmp_path, k=2)
    for epoch, success in [(0, 0.2), (1, 0.6), (2, 0.4), (3, 0.1), (4, 0.6)]:
        entry, dropped = top.admit(epoch, success)
        top.materialize(entry, dropped, source)
    assert [(e.epoch, e.success) for e in top.entries] == [(1, 0.6), (4, 0.6)]
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("best-")) == [
        "best-epoch00001-success0.600",
        "best-epoch00004-success0.600",
    ]
    assert (tmp_path / "best-epoch00001-success0.600" / "model.safetensors").read_bytes() == b"w"
    restored = TopK(tmp_path, 2, top.to_list())
    assert restored.entries == top.entries and restored.best.epoch == 1


def test_checkpoint_agent_factory_is_picklable_and_builds_a_working_agent(tmp_path):
    import pickle

    from isp.policies.base import make_policy
    from isp.train.checkpoint_eval import CheckpointAgentFactory

    make_policy("tiny_diffusion").save_pretrained(tmp_path / "ckpt")
    factory = pickle.loads(pickle.dumps(CheckpointAgentFactory(str(tmp_path / "ckpt"))))
    agent = factory()
    agent.reset()
    frame = {
        "image": np.zeros((24, 24, 3), np.uint8),
        "eef_pos": np.array([0.0, 0.0, 0.9]),
        "eef_quat": np.array([1.0, 0.0, 0.0, 0.0]),
        "gripper_qpos": np.array([0.04, -0.04]),
    }
    assert agent.act(frame).shape == (4, 10)
    with pytest.raises(CheckpointError, match="expected 'isp_so2'"):
        CheckpointAgentFactory(str(tmp_path / "ckpt"), expected_policy="isp_so2")()


def test_evaluation_agents_sample_with_the_episode_seed(tmp_path):
    """The runner binds each episode's seed before reset: the same episode gets the same sampling
    noise whatever torch's global generator holds (workers see episodes in any order)."""
    from isp.policies.base import make_policy
    from isp.train.checkpoint_eval import CheckpointAgentFactory, LoadedAgentFactory

    policy = make_policy("tiny_diffusion")
    policy.save_pretrained(tmp_path / "ckpt")
    frame = {
        "image": np.full((24, 24, 3), 90, np.uint8),
        "eef_pos": np.array([0.0, 0.0, 0.9]),
        "eef_quat": np.array([1.0, 0.0, 0.0, 0.0]),
        "gripper_qpos": np.array([0.04, -0.04]),
    }
    for agent in (CheckpointAgentFactory(str(tmp_path / "ckpt"))(), LoadedAgentFactory(policy)()):

        def first_chunk(seed, global_seed):
            torch.manual_seed(global_seed)
            if hasattr(agent, "bind"):  # as isp.sim.evaluate.run_episode does
                agent.bind(None, seed)
            agent.reset()
            return agent.act(frame)

        same = first_chunk(7, global_seed=0)
        assert np.array_equal(first_chunk(7, global_seed=1), same)
        assert not np.allclose(first_chunk(8, global_seed=0), same)


def test_the_optimiser_is_multi_tensor_adamw_with_the_per_parameter_arithmetic():
    """``make_optimizer`` (foreach) gives the weights of torch's per-parameter AdamW bit for bit."""
    from isp.train.learner import make_optimizer

    weights = []
    for foreach in (True, False):
        torch.manual_seed(0)
        net = torch.nn.Sequential(torch.nn.Linear(6, 8), torch.nn.Mish(), torch.nn.Linear(8, 3))
        if foreach:
            optimizer = make_optimizer(net.parameters(), 1e-2, (0.95, 0.999), 1e-6)
            assert optimizer.defaults["foreach"] is True
        else:
            optimizer = torch.optim.AdamW(
                net.parameters(), lr=1e-2, betas=(0.95, 0.999), weight_decay=1e-6, foreach=False
            )
        data = torch.randn(16, 6, generator=torch.Generator().manual_seed(1))
        for _ in range(5):
            optimizer.zero_grad()
            net(data).square().mean().backward()
            optimizer.step()
        weights.append(torch.cat([p.detach().flatten() for p in net.parameters()]))
    assert torch.equal(weights[0], weights[1])
