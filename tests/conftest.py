import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import pytest
import torch

# Under pytest-xdist (CI: -n 2 on 2 cores) each worker gets one thread: two workers x two OpenMP
# threads oversubscribe the cores, and OpenMP's spin-waiting then slows small kernels 10-60x.
if os.environ.get("PYTEST_XDIST_WORKER"):
    torch.set_num_threads(1)


@pytest.fixture
def generator() -> torch.Generator:
    """A seeded torch generator; tests draw their random inputs and weights from it."""
    return torch.Generator().manual_seed(0)
