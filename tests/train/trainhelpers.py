"""Helpers of the training tests: a small but real diffusion policy, data files and CLI runs.

``TinyDiffusion`` (registered as ``tiny_diffusion``) is a genuine DDPM policy on
:class:`isp.policies.diffusion_base.DiffusionPolicyBase`: a strided convolution and a mean pool encode
the (randomly cropped) image, an MLP on [image feature, proprio, noisy action, step embedding]
predicts the noise. Its training loss uses the global torch RNG (crop, noise, timestep), so
the resume test checks that RNG states are restored. It trains in milliseconds per step.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any, ClassVar

import torch
from torch import nn

from isp.data.synthetic import write_robomimic_file
from isp.policies.base import register_policy
from isp.policies.diffusion_base import DiffusionConfig, DiffusionPolicyBase

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]


@dataclasses.dataclass
class TinyDiffusionConfig(DiffusionConfig):
    presets: ClassVar[dict[str, dict[str, Any]]] = {"tiny": {}}
    hidden: int = 32
    n_obs_steps: int = 2
    horizon: int = 8
    n_action_steps: int = 4
    image_shape: tuple[int, int, int] = (3, 16, 16)
    num_train_timesteps: int = 20
    num_inference_steps: int | None = 4


@register_policy
class TinyDiffusion(DiffusionPolicyBase):
    name = "tiny_diffusion"
    config_class = TinyDiffusionConfig

    def __init__(self, config: TinyDiffusionConfig):
        super().__init__(config)
        h, T, H = config.hidden, config.n_obs_steps, config.horizon
        self.conv = nn.Conv2d(3, 8, kernel_size=4, stride=4)
        self.obs_mlp = nn.Sequential(nn.Linear(T * (8 + 9), h), nn.Mish())
        self.net = nn.Sequential(nn.Linear(h + H * 10 + 2, h), nn.Mish(), nn.Dropout(0.1), nn.Linear(h, H * 10))

    def encode_obs(self, obs):
        B, T = obs["image"].shape[:2]
        feat = self.conv(obs["image"].flatten(0, 1)).mean((-1, -2)).view(B, T, 8)
        proprio = torch.cat([obs["eef_pos"], obs["eef_quat"], obs["gripper_qpos"]], -1)
        return self.obs_mlp(torch.cat([feat, proprio], -1).flatten(1))

    def denoise_with_cond(self, cond, noisy_action, timestep):
        k = timestep.to(cond.dtype)[:, None] / self.config.num_train_timesteps
        x = torch.cat([cond, noisy_action.flatten(1), k.sin(), k.cos()], -1)
        return self.net(x).view_as(noisy_action)


def make_dataset(path: Path, n_demos: int = 6, length=(20, 26), seed: int = 0, image_size: int = 24, **kwargs) -> Path:
    """A small synthetic robomimic file with 24x24 images (the tiny policy crops to 16x16)."""
    return write_robomimic_file(path, n_demos=n_demos, length=length, image_size=image_size, seed=seed, **kwargs)


def recomputed_action_error(run_dir: Path) -> dict[str, float]:
    """The action error of ``run_dir``'s final weights (``checkpoints/latest``) computed anew as the
    trainer computes it (the same windows, seed and batch size): what the run's last record holds."""
    from isp.data import build_datasets
    from isp.policies.base import load_policy
    from isp.train.action_error import action_error, fixed_windows
    from isp.train.config import RunConfig
    from isp.train.run_data import RunData

    config = RunConfig.from_dict(json.loads((run_dir / "config.json").read_text()))
    data, t = RunData(*build_datasets(config.data)), config.train
    policy = load_policy(run_dir / "checkpoints" / "latest")
    values: dict[str, float] = {}
    for prefix, dataset in (("val", data.val), ("train_windows", data.unaugmented_train())):
        indices = fixed_windows(len(dataset), t.action_error_windows)
        values.update(action_error(policy, dataset, indices, seed=t.seed, batch_size=t.batch_size).as_record(prefix))
    return values


def cli_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(HERE), str(REPO / "src"), env.get("PYTHONPATH", "")])
    env.setdefault("OMP_NUM_THREADS", "1")
    env.setdefault("MUJOCO_GL", "egl")
    return env


def cli_command(*args: str) -> list[str]:
    """``python -c`` running ``isp`` with the tiny policy registered."""
    code = "import sys, trainhelpers; from isp.cli import main; sys.exit(main(sys.argv[1:]))"
    return [sys.executable, "-c", code, *args]


def run_cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        cli_command(*args), env=cli_env(), capture_output=True, text=True, timeout=timeout, check=False
    )
