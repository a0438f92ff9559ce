"""How much a trained policy's open-loop action error rests on its image, and where in the episode.

    python benchmarks/image_reliance.py RUN_DIR [--windows 256] [--checkpoint latest]

Rebuilds the run's validation windows from ``RUN_DIR/config.json`` (the held-out demos, unaugmented)
and predicts the executed part of each chunk (``n_action_steps`` actions) with the run's checkpoint,
as the training metric ``val/pos_err_mm`` does, three times: with the true observations, with the
images of other windows (one fixed permutation of the batch) and with the hand positions of other
windows. The error with shuffled images minus the true error is what the image contributes (0: the
policy does not look). Then the true error by the window's start step in its episode (10-step bins):
where in the task the policy is imprecise. Position errors in mm, means over two sampling seeds.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from isp.geometry.actions import split_action
from isp.policies.base import load_policy
from isp.train.distributed import DistContext
from isp.train.run_data import load_run_data
from isp.train.rundir import read_run_config


def position_errors(policy, obs: dict, target: torch.Tensor, real: torch.Tensor, seed: int) -> np.ndarray:
    """(B,) mean position error (mm) over each window's real executed steps."""
    policy.reset()
    predicted = policy.predict_action(obs, generator=torch.Generator().manual_seed(seed)).double()
    error = 1000 * torch.linalg.vector_norm(split_action(predicted)[0] - split_action(target)[0], dim=-1)
    return torch.where(real, error, torch.nan).nanmean(1).numpy()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--windows", type=int, default=256)
    parser.add_argument("--checkpoint", default="latest")
    args = parser.parse_args()
    config = read_run_config(args.run_dir)
    data = load_run_data(config.data, DistContext(), lambda message: None)
    if data.val is None or len(data.val) == 0:
        raise SystemExit(f"{args.run_dir}: the run has no validation windows (data.val_fraction = 0)")
    policy = load_policy(args.run_dir / "checkpoints" / args.checkpoint)
    policy.eval()
    windows = np.arange(0, len(data.val), max(1, len(data.val) // args.windows))[: args.windows]
    batch = data.val.__getitems__(windows.tolist()).batched
    first, k = policy.config.n_obs_steps - 1, policy.config.n_action_steps
    target, real = batch["action"][:, first : first + k].double(), ~batch["action_is_pad"][:, first : first + k]
    permutation = torch.randperm(len(windows), generator=torch.Generator().manual_seed(0))
    variants: dict[str, Callable[[dict], dict]] = {
        "true observations": lambda obs: obs,
        "images of other windows": lambda obs: {**obs, "image": obs["image"][permutation]},
        "hand positions of other windows": lambda obs: {**obs, "eef_pos": obs["eef_pos"][permutation]},
    }
    true_error = None
    with torch.no_grad():
        for name, change in variants.items():
            errors = np.mean(
                [position_errors(policy, change(dict(batch["obs"])), target, real, seed) for seed in (0, 1)], axis=0
            )
            true_error = errors if true_error is None else true_error
            print(f"{name:32s} position error {np.nanmean(errors):6.1f} mm over {len(windows)} validation windows")
    starts = data.val.window_starts(windows)
    for low in range(int(starts.min()), int(starts.max()) + 1, 10):
        chosen = (starts >= low) & (starts < low + 10)
        if chosen.any():
            print(
                f"  windows starting at steps {low:3d}-{low + 9:3d}: {chosen.sum():3d}, position error {np.nanmean(true_error[chosen]):5.1f} mm"
            )


if __name__ == "__main__":
    main()
