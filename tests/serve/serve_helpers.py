"""Helpers shared by the serving tests (a module name of its own: several test folders have a conftest)."""

from __future__ import annotations

import numpy as np


def make_frame(rng: np.random.Generator, size: int = 84) -> dict[str, np.ndarray]:
    """One random but valid robot frame (float64 proprioception, as the simulator gives it)."""
    quat = rng.normal(size=4)
    return {
        "image": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
        "eef_pos": np.array([0.0, 0.0, 0.9]) + 0.1 * rng.normal(size=3),
        "eef_quat": quat / np.linalg.norm(quat),
        "gripper_qpos": np.array([0.02, -0.02]) + 0.001 * rng.normal(size=2),
    }
