"""The policies shipped under ``pretrained/``: each loads, matches its model card, and acts.

The export itself (``isp.train.pretrained``) is tested on a tiny run: the card's facts come from the
run, the dataset and the evaluation it names, and a card for another checkpoint is refused."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from isp.errors import ConfigError
from isp.policies.base import load_policy
from isp.train.pretrained import CARD, export_pretrained, seed_ranges, sha256

ROOT = Path(__file__).resolve().parents[2] / "pretrained"
SHIPPED = sorted(p for p in ROOT.iterdir() if p.is_dir() and (p / CARD).is_file()) if ROOT.is_dir() else []


def test_the_repository_ships_the_quick_start_policy():
    assert "lift-isp_so2" in [p.name for p in SHIPPED]


@pytest.mark.parametrize("directory", SHIPPED, ids=lambda p: p.name)
def test_shipped_policy_matches_its_card_and_acts(directory):
    from isp.sim.env import make_env
    from isp.train.checkpoint_eval import checkpoint_camera, episode_seeded_agent

    card = json.loads((directory / CARD).read_text())
    assert directory.name == f"{card['task']}-{card['policy']}"
    assert sha256(directory / "model.safetensors") == card["sha256"]
    assert (directory / "model.safetensors").stat().st_size < 8 * 2**20  # a few MB at most
    policy = load_policy(directory, expected_policy=card["policy"])
    assert sum(p.numel() for p in policy.parameters()) == card["parameters"]
    assert all(torch.isfinite(p).all() for p in policy.parameters())
    assert f"{100 * card['success']['rate']:.0f}%" in (directory / "README.md").read_text()
    # one chunk of actions from a real frame of its task, through the camera pipeline it was trained with
    agent = episode_seeded_agent(policy, "cpu", checkpoint_camera(directory))
    with make_env(task=card["task"], image_size=card["data"]["image_size"]) as env:
        frame = env.reset(seed=123)
        if hasattr(agent, "bind"):
            agent.bind(env, 123)
        agent.reset()
        chunk = np.asarray(agent.act(frame))
        start = frame["eef_pos"]
    assert chunk.shape == (policy.config.n_action_steps, 10) and np.isfinite(chunk).all()
    assert np.linalg.norm(chunk[0, :3] - start) < 0.1  # the first action is near the hand, not anywhere


def test_seed_ranges():
    assert seed_ranges([5, 0, 1, 2, 6, 9]) == "0-2, 5-6, 9"
    assert seed_ranges([100000 + i for i in range(50)]) == "100000-100049"


@pytest.mark.slow
def test_export_writes_the_policy_and_a_card_read_from_the_run(tmp_path):
    from isp.sim.generate import generate
    from isp.train.checkpoint_eval import evaluate_checkpoint, write_results
    from isp.train.config import build_run_config
    from isp.train.trainer import train

    data = tmp_path / "lift.hdf5"
    generate("lift", 2, data, workers=1, image_size=48, progress=False)
    config = build_run_config(
        "isp_so2",
        data,
        n_demos=2,
        preset="tiny",
        overrides={
            "train.max_steps": "2",
            "train.epochs": "100",
            "train.batch_size": "4",
            "train.num_workers": "0",
            "train.rollout_every": "0",
            "train.val_every": "0",
            "train.action_error_every": "0",
            "train.progress": "false",
            "train.device": "cpu",
            "data.val_fraction": "0",
            "data.rotation_augmentation": "false",
        },
    )
    result = train(config, tmp_path / "run", echo=lambda message: None)
    summary = evaluate_checkpoint(
        result.checkpoint,
        task="lift",
        episodes=2,
        seed=500,
        workers=1,
        env_kwargs={"image_size": 48, "horizon": 5},
        progress=False,
        echo=lambda m: None,
    )
    write_results(tmp_path / "results.json", summary, result.checkpoint)
    out = export_pretrained(tmp_path / "run", tmp_path / "results.json", tmp_path / "pretrained" / "lift-isp_so2")
    card = json.loads((out / CARD).read_text())
    assert card["policy"] == "isp_so2" and card["preset"] == "tiny" and card["task"] == "lift"
    assert card["data"]["demos"] == 2 and card["data"]["generator_seeds"] == "0-1"
    assert card["training"]["step"] == 2 and card["success"]["episode_seeds"] == "500-501"
    assert card["sha256"] == sha256(out / "model.safetensors") == sha256(result.checkpoint / "model.safetensors")
    assert "seeds 500-501" in (out / "README.md").read_text()
    loaded = load_policy(out)
    assert all(
        torch.equal(a, b)
        for a, b in zip(loaded.state_dict().values(), load_policy(result.checkpoint).state_dict().values())
    )
    # the run's own evaluation of its last checkpoint (train.rollout_every=0: there is none)
    with pytest.raises(ConfigError, match="no evaluation at step 2"):
        export_pretrained(tmp_path / "run", None, tmp_path / "y", checkpoint=result.checkpoint)
    # an evaluation of another checkpoint does not vouch for this one
    other = json.loads((tmp_path / "results.json").read_text())
    other["checkpoint"] = str(tmp_path / "elsewhere")
    (tmp_path / "other.json").write_text(json.dumps(other))
    with pytest.raises(ConfigError, match="not of"):
        export_pretrained(tmp_path / "run", tmp_path / "other.json", tmp_path / "x", checkpoint=result.checkpoint)
