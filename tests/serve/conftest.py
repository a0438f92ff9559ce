"""Fixtures for the serving tests: a real tiny policy, its checkpoint, and a server on a free loopback port."""

from __future__ import annotations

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
