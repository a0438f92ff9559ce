"""Fixtures for the serving tests: a real tiny policy, its checkpoint, and a server on a free loopback port."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import isp
from isp.serve.server import PolicyServer, ServerThread

POLICY = "diffusion_policy"


@pytest.fixture(scope="session")
def policy():
    torch.manual_seed(0)
    # two DDIM steps: the serving tests exercise transport and state, not sample quality
    return isp.make_policy(POLICY, preset="tiny", num_inference_steps=2).eval()


@pytest.fixture(scope="session")
def checkpoint(tmp_path_factory, policy):
    return policy.save_pretrained(tmp_path_factory.mktemp("serve") / "checkpoint")


@pytest.fixture
def server(policy):
    with ServerThread(PolicyServer(policy, max_sessions=20)) as running:
        yield running


def make_frame(rng: np.random.Generator, size: int = 84) -> dict[str, np.ndarray]:
    """One random but valid robot frame (float64 proprioception, as the simulator gives it)."""
    quat = rng.normal(size=4)
    return {
        "image": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
        "eef_pos": np.array([0.0, 0.0, 0.9]) + 0.1 * rng.normal(size=3),
        "eef_quat": quat / np.linalg.norm(quat),
        "gripper_qpos": np.array([0.02, -0.02]) + 0.001 * rng.normal(size=2),
    }
