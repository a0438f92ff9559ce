"""Sample windows over episodes, as Diffusion Policy's sequence sampler.

A sample with current step t covers the window ``s = t - T + 1, ..., s + horizon - 1``: its first
T steps are the observations, all ``horizon`` steps the actions. Windows start at
``s = -(T - 1)`` (pad_before = T - 1) and end at ``s + horizon - 1 = L - 1 + pad_after``; steps
outside ``[0, L)`` repeat the first / last frame and are flagged in the pad masks.
"""

from __future__ import annotations

import numpy as np

from isp.errors import DatasetError


def window_counts(lengths: np.ndarray, n_obs_steps: int, horizon: int, pad_after: int) -> np.ndarray:
    """(E,) windows per episode: ``L - horizon + pad_after + T`` (may be <= 0 for short episodes)."""
    return np.asarray(lengths, np.int64) - horizon + pad_after + n_obs_steps


def sample_windows(
    lengths: np.ndarray, n_obs_steps: int, horizon: int, pad_after: int, names: list[str], path: str
) -> tuple[np.ndarray, np.ndarray]:
    """(S,) episode position and (S,) window start ``s`` of every sample, episode by episode.

    An episode too short for a single window raises a DatasetError naming it (not dropped).
    """
    counts = window_counts(lengths, n_obs_steps, horizon, pad_after)
    if (counts <= 0).any():
        e = int(np.flatnonzero(counts <= 0)[0])
        need = horizon - pad_after - n_obs_steps + 1
        raise DatasetError(
            f"{path}: {names[e]}: {int(lengths[e])} steps, too short for one sample (needs >= {need} with "
            f"horizon {horizon}, n_obs_steps {n_obs_steps}, pad_after {pad_after}); lower horizon or raise pad_after"
        )
    episode = np.repeat(np.arange(len(counts)), counts)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    start = np.arange(int(counts.sum())) - np.repeat(first, counts) - (n_obs_steps - 1)
    return episode.astype(np.int64), start.astype(np.int64)
