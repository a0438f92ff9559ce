"""A run killed with SIGKILL and resumed ends with the same weights, and logs the same figures, as an uninterrupted run."""

from __future__ import annotations

import json
import signal
import subprocess
import time

import pytest
import safetensors.torch
import torch
from trainhelpers import cli_command, cli_env, make_dataset, run_cli

EPOCHS = 12
ARGS = [
    "train.rollout_every=0",
    f"train.epochs={EPOCHS}",
    "train.batch_size=8",
    "train.num_workers=0",
    "data.val_fraction=0.2",
    "train.checkpoint_every=1",
    "train.progress=false",
    "train.lr=3e-3",
    "train.lr_warmup_steps=5",
    "train.log_every=3",
    "data.rotation_augmentation=true",
    "data.color_jitter=true",
    "train.action_error_every=1",
    "train.action_error_windows=8",
]


def _latest_epoch(run_dir) -> int:
    try:
        return json.loads((run_dir / "checkpoints/latest/config.json").read_text())["metadata"]["epoch"]
    except (FileNotFoundError, json.JSONDecodeError, KeyError):
        return -1


def _records(run_dir, kind: str) -> list[dict]:
    """The ``kind`` records of metrics.jsonl without their wall times."""
    records = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k != "time"} for r in records if r["kind"] == kind]


def _final_state(run_dir) -> dict[str, torch.Tensor]:
    latest = run_dir / "checkpoints/latest"
    out = {f"ema/{k}": v for k, v in safetensors.torch.load_file(str(latest / "model.safetensors")).items()}
    out.update(safetensors.torch.load_file(str(latest / "training_state.safetensors")))
    return out


@pytest.mark.slow
def test_kill_and_resume_matches_uninterrupted_run(tmp_path):
    data = make_dataset(tmp_path / "demos.hdf5", n_demos=6)
    common = ["train", "--policy", "tiny_diffusion", "--dataset", str(data), *ARGS]

    straight = tmp_path / "straight"
    done = run_cli(*common, "--out", str(straight))
    assert done.returncode == 0, done.stderr[-2000:]

    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        cli_command(*common, "--out", str(killed)),
        env=cli_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 120
    while _latest_epoch(killed) < 3 and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    time.sleep(0.1)  # into the next epoch: the kill loses part of an epoch
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, f"the run ended before it was killed: {proc.stderr.read()[-2000:]}"
    state = json.loads((killed / "checkpoints/latest/training_state.json").read_text())["state"]
    assert 3 <= state["epoch"] < EPOCHS and not state["finished"]

    resumed = run_cli("train", "--resume", str(killed))
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert f"resumed at epoch {state['epoch']}" in resumed.stdout

    a, b = _final_state(straight), _final_state(killed)
    assert set(a) == set(b)
    mismatched = [k for k in a if not torch.equal(a[k], b[k])]
    assert not mismatched, f"{len(mismatched)} tensors differ, e.g. {mismatched[:5]}"
    assert any(k.startswith("optimizer.state") for k in a) and "ema/normalizer_scale" in a

    def epoch_losses(run_dir):
        return [(r["epoch"], r["step"], r["train/loss"], r["val/loss"]) for r in _records(run_dir, "epoch")]

    assert epoch_losses(straight) == epoch_losses(killed)
    assert len(epoch_losses(killed)) == EPOCHS
    # the action error runs under saved-and-restored RNG states with a seeded generator: same figures
    assert _records(straight, "action_error") == _records(killed, "action_error")
    assert len(_records(killed, "action_error")) == EPOCHS

    again = run_cli("train", "--resume", str(killed))
    assert again.returncode == 2 and "has finished" in again.stderr


def test_time_limited_session_resumes_inside_the_epoch(tmp_path):
    """A session stopped by train.time_limit_min is not finished: --resume continues it from inside the
    epoch and ends with the weights of a run that was never stopped."""
    data = make_dataset(tmp_path / "demos.hdf5", n_demos=6)
    args = [a for a in ARGS if not a.startswith("train.epochs")] + ["train.epochs=2", "train.checkpoint_every=2"]
    common = ["train", "--policy", "tiny_diffusion", "--dataset", str(data), *args]
    straight = tmp_path / "straight"
    assert run_cli(*common, "--out", str(straight)).returncode == 0

    stopped = tmp_path / "stopped"
    first = run_cli(*common, "train.time_limit_min=1e-6", "--out", str(stopped))  # stops after its first step
    assert first.returncode == 0, first.stderr[-2000:]
    assert "time limit" in first.stdout and "isp train --resume" in first.stdout
    state = json.loads((stopped / "checkpoints/latest/training_state.json").read_text())["state"]
    assert state["step"] == 1 and state["epoch"] == 0 and not state["finished"]
    assert "stopped at its time limit" in (stopped / "report.md").read_text()
    assert [r["step"] for r in _records(stopped, "action_error")] == [1]  # measured where the session stopped

    resumed = run_cli("train", "--resume", str(stopped), "train.time_limit_min=600")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    a, b = _final_state(straight), _final_state(stopped)
    mismatched = [k for k in a if not torch.equal(a[k], b[k])]
    assert set(a) == set(b) and not mismatched, f"{len(mismatched)} tensors differ, e.g. {mismatched[:5]}"
    assert json.loads((stopped / "checkpoints/latest/training_state.json").read_text())["state"]["finished"]
    assert _records(straight, "action_error") == _records(stopped, "action_error")
