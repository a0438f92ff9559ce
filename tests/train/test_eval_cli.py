"""``isp eval`` through its command line: which checkpoint of a run it picks, and rotated frames in one
and in two simulator workers."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
import pytest
import torch

import isp
from isp.cli import main
from isp.errors import CheckpointError, ConfigError
from isp.policies.frame_rotation import parse_frame_rotation, rotation_file_name
from isp.train.checkpoint_eval import set_sampler
from isp.train.cli_eval import resolve_checkpoint

HORIZON = 6


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """An untrained tiny isp_so2 (C8) whose metadata names lift with 6-step episodes (registered
    policies only: spawned simulator workers load it without the tests' imports)."""
    torch.manual_seed(0)
    policy = isp.make_policy("isp_so2", "tiny", num_inference_steps=2)
    return policy.save_pretrained(
        tmp_path_factory.mktemp("ckpt") / "policy", metadata={"task": "lift", "eval_env": {"horizon": HORIZON}}
    )


def _video(out: Path) -> np.ndarray:
    [path] = (out / "videos").glob("*.mp4")
    return np.stack(imageio.mimread(path)).astype(np.float64)


def test_an_unreadable_best_checkpoint_is_named_and_passed_over(checkpoint, tmp_path, capsys):
    root = tmp_path / "run" / "checkpoints"
    shutil.copytree(checkpoint, root / "latest")
    broken = shutil.copytree(checkpoint, root / "best-epoch4-success0.5000")
    (broken / "config.json").write_text("{not json")
    messages: list[str] = []
    assert resolve_checkpoint(tmp_path / "run", say=messages.append) == root / "latest"
    [message] = messages
    assert message.startswith(
        f"[eval] warning: skipped the unreadable best checkpoint {broken} ({broken / 'config.json'}: corrupted JSON"
    )
    assert message.endswith("; evaluating latest instead")

    readable = shutil.copytree(checkpoint, root / "best-epoch2-success0.2500")
    nameless = shutil.copytree(checkpoint, root / "best-of-the-run")
    messages.clear()
    assert resolve_checkpoint(tmp_path / "run", say=messages.append) == readable
    assert [m.split(" (")[0] for m in messages] == [
        f"[eval] warning: skipped the unreadable best checkpoint {p}" for p in (broken, nameless)
    ]
    assert "its name is not best-epochN-successX" in messages[1] and all(
        m.endswith(f"evaluating {readable.name} instead") for m in messages
    )

    for path in (root / "latest", readable, nameless):
        shutil.rmtree(path)
    with pytest.raises(
        CheckpointError, match=r"no checkpoint yet; best-epoch4-success0.5000 is unreadable \(.*corrupted JSON"
    ):
        resolve_checkpoint(tmp_path / "run", say=messages.append)

    # the command line says so before it evaluates the fallback
    shutil.copytree(checkpoint, root / "latest")
    assert (
        main(["eval", "--checkpoint", str(tmp_path / "run"), "--episodes", "1", "--video", "0", "--no-progress"]) == 0
    )
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith(f"[eval] warning: skipped the unreadable best checkpoint {broken} (") and out[0].endswith(
        "evaluating latest instead"
    )
    assert out[1].startswith(f"[eval] checkpoint {root / 'latest'} (isp_so2")


@pytest.mark.slow
def test_frame_rotation_through_the_cli_in_one_and_two_workers(checkpoint, capsys):
    """The same rotated-frame episodes, in-process and in spawned workers: same per-episode results and
    the same first-episode video (the video of an unrotated run differs by ~18 grey levels per pixel)."""
    results, videos = {}, {}
    runs = {"z:45 x1": ("z:45", 1, 2), "z:45 x2": ("z:45", 2, 2), "x:90,y:90 x1": ("x:90,y:90", 1, 1)}
    for label, (spec, workers, episodes) in runs.items():
        argv = [
            "eval",
            "--checkpoint",
            str(checkpoint),
            "--frame-rotation",
            spec,
            "--episodes",
            str(episodes),
            "--workers",
            str(workers),
            "--video",
            "1",
            "--no-progress",
        ]
        if label != "z:45 x1":  # the first run takes the default directory, named by the rotation
            argv += ["--out", str(checkpoint.parent / label.replace(" ", "-"))]
        assert main(argv) == 0
        stdout = capsys.readouterr().out
        assert f"{workers} worker(s)" in stdout
        out = Path(stdout.rsplit("[eval] results in ", 1)[1].strip()).parent
        results[label], videos[label] = json.loads((out / "results.json").read_text()), _video(out)
        in_group = spec == "z:45"  # z:45 is in isp_so2's C8; the tilt is not
        relation = "in the policy's symmetry group" if in_group else "outside the policy's symmetry group"
        assert f"[eval] frame rotation {spec}: {relation}" in stdout
        assert results[label]["frame_rotation"] == pytest.approx(
            parse_frame_rotation(spec).reshape(9).tolist(), abs=1e-12
        )
        assert results[label]["frame_rotation_in_symmetry_group"] is in_group
        assert results[label]["episodes"] == episodes and results[label]["horizon"] == HORIZON
        assert results[label]["per_episode"] == [
            {"seed": 100_000 + i, "success": False, "steps": HORIZON} for i in range(episodes)
        ]
    first = checkpoint.parent / f"policy-eval-lift-seed100000-n2-frame-{rotation_file_name('z:45')}"
    assert json.loads((first / "results.json").read_text()) == results["z:45 x1"]
    one, two = results["z:45 x1"], results["z:45 x2"]
    assert {k: v for k, v in one.items() if k != "eval/seconds"} == {
        k: v for k, v in two.items() if k != "eval/seconds"
    }
    assert videos["z:45 x1"].shape == videos["z:45 x2"].shape == (HORIZON + 1, 336, 672, 3)
    assert np.abs(videos["z:45 x1"] - videos["z:45 x2"]).mean() < 1.0
    assert np.abs(videos["z:45 x1"] - videos["x:90,y:90 x1"]).mean() > 5.0  # the comparison tells episodes apart


@pytest.mark.parametrize(
    "spec, message",
    [
        ("ddim:0", "expected NAME or NAME:STEPS with STEPS >= 1"),
        ("ddim:x", "expected NAME or NAME:STEPS"),
        (":4", "expected NAME or NAME:STEPS"),
        ("euler:2", "a policy trained with objective 'diffusion' samples with one of ddim, ddpm"),
    ],
)
def test_a_wrong_sampler_is_one_line_before_any_simulator(checkpoint, capsys, spec, message):
    argv = ["eval", "--checkpoint", str(checkpoint), "--sampler", spec, "--episodes", "1", "--no-progress"]
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert message in captured.err and "[eval] isp_so2 on" not in captured.out


def test_a_policy_without_a_sampler_refuses_one():
    policy = isp.make_policy("act", "tiny")
    with pytest.raises(ConfigError, match="a act policy has no sampler to choose"):
        set_sampler(policy, "ddim:4")


@pytest.mark.slow
def test_sampler_through_the_cli_in_one_and_two_workers(checkpoint, capsys):
    """``--sampler`` reaches the policy in-process and in spawned workers: DDIM at the checkpoint's own
    2 steps films the same episode as no option, DDIM at 1 step another one, in 1 worker and in 2."""
    videos, results = {}, {}
    for label, sampler, workers in (
        ("own", None, 1),
        ("ddim2", "ddim:2", 1),
        ("ddim1", "ddim:1", 1),
        ("ddim1 x2", "ddim:1", 2),
    ):
        out = checkpoint.parent / f"sampler-{label.replace(' ', '-')}"
        argv = ["eval", "--checkpoint", str(checkpoint), "--episodes", "1", "--workers", str(workers)]
        argv += ["--video", "1", "--no-progress", "--out", str(out)] + (
            [] if sampler is None else ["--sampler", sampler]
        )
        assert main(argv) == 0
        capsys.readouterr()
        results[label], videos[label] = json.loads((out / "results.json").read_text()), _video(out)
    assert "sampler" not in results["own"] and results["ddim1 x2"]["sampler"] == "ddim:1"
    assert np.abs(videos["own"] - videos["ddim2"]).mean() < 1.0
    assert np.abs(videos["ddim1"] - videos["ddim1 x2"]).mean() < 1.0
    assert np.abs(videos["own"] - videos["ddim1"]).mean() > 2.0  # one step samples other actions
