"""Open-loop action error: how far a policy's sampled actions are from the demonstrated ones.

For fixed windows of the data (no augmentation), ``predict_action`` samples the chunk that would be
executed at the window's current step, a_hat_{t..t+k-1} (k = n_action_steps), and it is compared
with the recorded actions a_{t..t+k-1} over the steps that are real (not edge padding):

    position error   ||p_hat - p||                         (mm, mean over steps and windows)
    rotation error   angle(R_hat^T R)                     (degrees, geodesic)
    gripper accuracy mean [sign(g_hat) == sign(g)]        (fraction of steps)

A policy that fits its demos well enough to replay them has errors of a few mm and degrees and a
gripper accuracy near 1; the diffusion loss alone does not say that. The sampling noise comes from
a seeded generator, so the figures of one checkpoint are reproducible.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from isp.geometry.actions import split_action
from isp.geometry.rotations import geodesic_angle
from isp.policies.base import Policy

if TYPE_CHECKING:
    from isp.data import SequenceDataset

#: the keys a record gets, prefixed by the split name ("val/", "train_windows/")
ERROR_KEYS = ("pos_err_mm", "rot_err_deg", "gripper_acc")


@dataclass(frozen=True)
class ActionError:
    """Mean errors over the real steps of the compared windows."""

    pos_err_mm: float
    rot_err_deg: float
    gripper_acc: float
    n_windows: int

    def as_record(self, prefix: str) -> dict[str, float]:
        return {f"{prefix}/{key}": float(getattr(self, key)) for key in ERROR_KEYS}


def fixed_windows(n_samples: int, count: int) -> np.ndarray:
    """``count`` sample indices spread evenly over ``range(n_samples)`` (all of them when fewer)."""
    if n_samples <= count:
        return np.arange(n_samples)
    return np.unique(np.linspace(0, n_samples - 1, count).round().astype(np.int64))


@torch.no_grad()
def action_error(
    policy: Policy, dataset: SequenceDataset, indices: np.ndarray, seed: int = 0, batch_size: int = 64
) -> ActionError | None:
    """:class:`ActionError` of ``policy`` (in eval mode: central crops) on ``dataset``'s windows ``indices``.

    ``dataset`` is an unaugmented :class:`isp.data.dataset.SequenceDataset` (``train=False``;
    ValueError otherwise). Each batch of windows is predicted from a reset policy, so a policy
    with per-episode state (ACT's temporal ensembling) sees every window as an episode start.
    Returns None when there is no window to compare.
    """
    if dataset.train:
        raise ValueError("action_error: the dataset augments its windows (train=True); compare on an unaugmented view")
    indices = np.asarray(indices, np.int64)
    if len(indices) == 0:
        return None
    config = policy.config
    start, k = config.n_obs_steps - 1, config.n_action_steps
    device = next(policy.parameters()).device
    generator = torch.Generator(device=device).manual_seed(seed)
    was_training = policy.training
    policy.eval()
    pos, rot, grip = [], [], []
    try:
        for first in range(0, len(indices), batch_size):
            batch = dataset.__getitems__(indices[first : first + batch_size].tolist()).batched
            obs = {key: value.to(device) for key, value in batch["obs"].items()}
            policy.reset()
            predicted = policy.predict_action(obs, generator=generator).double().cpu()
            target = batch["action"][:, start : start + k].double()
            real = ~batch["action_is_pad"][:, start : start + k]
            p_hat, r_hat, g_hat = split_action(predicted)
            p, r, g = split_action(target)
            pos.append(torch.linalg.vector_norm(p_hat - p, dim=-1)[real])
            rot.append(torch.as_tensor(geodesic_angle(r_hat, r))[real])
            grip.append((torch.sign(g_hat[..., 0]) == torch.sign(g[..., 0]))[real].double())
    finally:
        policy.reset()
        policy.train(was_training)
    pos_t, rot_t, grip_t = torch.cat(pos), torch.cat(rot), torch.cat(grip)
    return ActionError(
        pos_err_mm=1000.0 * float(pos_t.mean()),
        rot_err_deg=float(torch.rad2deg(rot_t).mean()),
        gripper_acc=float(grip_t.mean()),
        n_windows=len(indices),
    )
