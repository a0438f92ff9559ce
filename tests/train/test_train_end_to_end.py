"""Tiny end-to-end: generated dataset -> isp train (real ISP policy) -> checkpoint -> load -> predict -> eval."""

from __future__ import annotations

import json

import pytest
import torch
from trainhelpers import recomputed_action_error

import isp
from isp.cli import main
from isp.data.synthetic import write_robomimic_file


@pytest.mark.slow
def test_train_checkpoint_load_predict_eval(tmp_path, capsys):
    # raw 64x64 frames through the camera pipeline (crop 56, resize 48); the simulator's 84x84 frames
    # at evaluation go through the same pipeline, stored with the checkpoint
    data = write_robomimic_file(tmp_path / "lift.hdf5", n_demos=3, length=(12, 14), image_size=64, seed=1)
    run_dir = tmp_path / "run"
    code = main(
        [
            "train",
            "--policy",
            "isp_so2",
            "--preset",
            "tiny",
            "--dataset",
            str(data),
            "--out",
            str(run_dir),
            "--device",
            "cpu",
            "train.max_steps=2",
            "train.batch_size=4",
            "train.num_workers=0",
            "train.progress=false",
            "data.val_fraction=0.34",
            "train.rollout_every=1",
            "train.n_eval_episodes=1",
            "train.eval_horizon=8",
            "train.eval_videos=1",
            "policy.num_inference_steps=2",
            "data.camera_crop=56",
            "data.camera_resize=48",
        ]
    )
    out = capsys.readouterr().out
    assert code == 0, out[-3000:]
    assert "evaluation on 'lift'" in out and "success rate" in out
    assert "the policy sees 44x44 crops of the 48x48 camera images: random crops in training" in out

    config = json.loads((run_dir / "config.json").read_text())
    assert config["policy"] == "isp_so2" and config["preset"] == "tiny" and config["train"]["max_steps"] == 2
    records = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    evals = [r for r in records if r["kind"] == "eval"]
    assert len(evals) == 1 and evals[0]["episodes"] == 1 and evals[0]["eval/mean_length"] == 8
    errors = [r for r in records if r["kind"] == "action_error"]  # with the evaluation
    assert len(errors) == 1 and errors[0]["step"] == evals[0]["step"] == 2
    logged = {key: value for key, value in errors[0].items() if key.startswith(("val/", "train_windows/"))}
    assert logged == pytest.approx(recomputed_action_error(run_dir), rel=1e-6)  # of the final weights (float32)
    assert (run_dir / evals[0]["videos"][0]).stat().st_size > 0
    report = (run_dir / "report.md").read_text()
    assert (
        "## Evaluations" in report
        and (run_dir / "plots/loss.png").is_file()
        and (run_dir / "plots/success.png").is_file()
    )
    assert (run_dir / "plots/action_error.png").is_file()
    best = [p.name for p in (run_dir / "checkpoints").iterdir() if p.name.startswith("best-")]
    assert len(best) == 1

    # the checkpoint is a policy directory: EMA weights, the fitted normaliser, the config
    policy = isp.load_policy(run_dir / "checkpoints/latest", expected_policy="isp_so2")
    state = json.loads((run_dir / "checkpoints/latest/training_state.json").read_text())["state"]
    assert state["step"] == 2 and state["finished"]
    metadata = json.loads((run_dir / "checkpoints/latest/config.json").read_text())["metadata"]
    assert metadata["camera"] == {"crop": 56, "resize": 48, "interpolation": "area"}
    assert float(policy.normalizer_scale) != 1.0
    c = policy.config
    obs = {
        "image": torch.randint(0, 256, (1, c.n_obs_steps, 3, 48, 48), dtype=torch.uint8),
        "eef_pos": torch.tensor([[[0.0, 0.0, 0.95]]]).expand(1, c.n_obs_steps, 3),
        "eef_quat": torch.tensor([[[1.0, 0.0, 0.0, 0.0]]]).expand(1, c.n_obs_steps, 4),
        "gripper_qpos": torch.tensor([[[0.04, -0.04]]]).expand(1, c.n_obs_steps, 2),
    }
    action = policy.predict_action(obs)
    assert action.shape == (1, c.n_action_steps, 10) and torch.isfinite(action).all()

    # isp eval on the run directory picks its best checkpoint and the training's task and horizon
    code = main(["eval", "--checkpoint", str(run_dir), "--episodes", "1", "--video", "0", "--no-progress"])
    out = capsys.readouterr().out
    assert code == 0, out[-3000:]
    results_path = next((run_dir / "evals").glob("best-*-lift-seed100000-n1/results.json"))
    results = json.loads(results_path.read_text())
    assert results["task"] == "lift" and results["episodes"] == 1 and results["per_episode"][0]["steps"] == 8
    assert results["eval/success_rate"] == 0.0 and results["per_episode"][0]["success"] is False  # no lift in 8 steps
    # a second identical evaluation does not overwrite the first
    assert main(["eval", "--checkpoint", str(run_dir), "--episodes", "1", "--video", "0", "--no-progress"]) == 2
    assert "already holds evaluation results" in capsys.readouterr().err
