"""``isp serve``: start-up errors exit non-zero with one clear line; a real run serves and stops on SIGINT."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys

import numpy as np
import pytest
from serve_helpers import make_frame

from isp.cli import main
from isp.client import PolicyClient


def test_missing_checkpoint(tmp_path, capsys):
    assert main(["serve", "--checkpoint", str(tmp_path / "nope")]) == 2
    assert "not a checkpoint directory" in capsys.readouterr().err


def test_corrupted_weights(checkpoint, tmp_path, capsys):
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "config.json").write_text((checkpoint / "config.json").read_text())
    (broken / "model.safetensors").write_bytes(b"\x00\x01 not safetensors")
    assert main(["serve", "--checkpoint", str(broken)]) == 2
    err = capsys.readouterr().err
    assert "model.safetensors: corrupted weights file" in err and "Traceback" not in err


def test_bad_camera_metadata(policy, tmp_path, capsys):
    path = policy.save_pretrained(tmp_path / "ckpt", metadata={"camera": {"crop": 480, "zoom": 2}})
    assert main(["serve", "--checkpoint", str(path)]) == 2
    assert "config.json: metadata.camera" in capsys.readouterr().err


def test_beyond_loopback_needs_token(checkpoint, capsys, monkeypatch):
    monkeypatch.delenv("ISP_SERVE_TOKEN", raising=False)
    assert main(["serve", "--checkpoint", str(checkpoint), "--host", "0.0.0.0", "--port", "0"]) == 2
    assert "--token is required" in capsys.readouterr().err


def test_serve_subprocess(checkpoint):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "isp.cli", "serve", "--checkpoint", str(checkpoint), "--port", "0", "--threads", "1"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 60)
        assert ready, "isp serve printed nothing within 60 s"
        line = proc.stdout.readline()
        assert "isp serve:" in line and "ws://127.0.0.1:" in line, line + proc.stderr.read()
        url = line.split(" on ")[1].split()[0]
        with PolicyClient(url) as client:
            client.reset(seed=0)
            action = client.get_action(make_frame(np.random.default_rng(0)))
            assert action.shape == (client.metadata["n_action_steps"], 10)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0
        assert "stopped" in proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize("device", ["cuda:7", "gpu", "mps"])
def test_unusable_device(checkpoint, device, capsys):
    import torch

    if torch.cuda.device_count() > 7:
        pytest.skip("this machine has a cuda:7")
    assert main(["serve", "--checkpoint", str(checkpoint), "--device", device]) == 2
    assert f"--device {device}" in capsys.readouterr().err.replace("'", "")


def test_tls_flags_go_together(checkpoint, tmp_path, capsys):
    assert main(["serve", "--checkpoint", str(checkpoint), "--tls-cert", str(tmp_path / "cert.pem")]) == 2
    assert "--tls-cert and --tls-key go together" in capsys.readouterr().err
    assert (
        main(
            [
                "serve",
                "--checkpoint",
                str(checkpoint),
                "--tls-cert",
                str(tmp_path / "c.pem"),
                "--tls-key",
                str(tmp_path / "k.pem"),
            ]
        )
        == 2
    )
    assert "c.pem: TLS certificate or key file not found" in capsys.readouterr().err
