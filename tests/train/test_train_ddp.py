"""Two data-parallel CPU processes (gloo, launched by torchrun) train in lockstep."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import safetensors.torch
import torch
from trainhelpers import HERE, cli_env, make_dataset


@pytest.mark.slow
def test_two_gloo_processes_end_with_identical_weights(tmp_path):
    data = make_dataset(tmp_path / "demos.hdf5", n_demos=5)
    run_dir = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nnodes",
        "1",
        "--nproc_per_node",
        "2",
        str(HERE / "ddp_driver.py"),
        str(tmp_path),
        "--policy",
        "tiny_diffusion",
        "--dataset",
        str(data),
        "--out",
        str(run_dir),
        "--device",
        "cpu",
        "train.rollout_every=0",
        "train.epochs=2",
        "train.batch_size=8",
        "train.num_workers=0",
        "train.progress=false",
        "train.lr=3e-3",
        "train.lr_warmup_steps=2",
        "data.val_fraction=0.2",
        "train.log_every=2",
    ]
    done = subprocess.run(cmd, env=cli_env(), capture_output=True, text=True, timeout=180, check=False)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    assert "data-parallel over 2 processes; global batch 8 = 2 x 4" in done.stdout

    rank0 = safetensors.torch.load_file(str(tmp_path / "rank0.safetensors"))
    rank1 = safetensors.torch.load_file(str(tmp_path / "rank1.safetensors"))
    initial = trainhelpers_initial_weights()
    assert set(rank0) == set(rank1)
    assert all(torch.equal(rank0[k], rank1[k]) for k in rank0)
    weights = [k for k in initial if not k.startswith("normalizer")]
    assert all(not torch.equal(rank0[k], initial[k]) for k in weights), "training did not move every weight"

    # one process only wrote the run directory; steps per epoch as with one process and the full batch
    records = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    epochs = [r for r in records if r["kind"] == "epoch"]
    state = json.loads((run_dir / "checkpoints/latest/training_state.json").read_text())["state"]
    assert len(epochs) == 2 and state["world_size"] == 2 and len(state["rng"]) == 2
    # rank 0 alone measures the action error (without rollouts: with every validation) while rank 1 waits
    assert [r["epoch"] for r in records if r["kind"] == "action_error"] == [0, 1]
    windows = int(done.stdout.split(" training windows")[0].rsplit(" ", 1)[1])
    assert state["step"] == 2 * -(-windows // 8)
    saved = safetensors.torch.load_file(str(run_dir / "checkpoints/latest/training_state.safetensors"))
    assert not torch.equal(saved["rng.0.torch"], saved["rng.1.torch"]), "both processes drew the same noise"
    assert all(torch.equal(saved[f"model.{k}"], rank0[k]) for k in rank0)


def trainhelpers_initial_weights() -> dict[str, torch.Tensor]:
    from isp.policies.base import make_policy
    from isp.train.trainer import seed_everything

    seed_everything(0)
    return make_policy("tiny_diffusion").state_dict()
