import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import pytest
import torch


@pytest.fixture
def generator() -> torch.Generator:
    """A seeded torch generator; tests draw their random inputs and weights from it."""
    return torch.Generator().manual_seed(0)
