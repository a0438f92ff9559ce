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


def pytest_collection_modifyitems(config, items):
    """Spread the ``heavy`` tests (the closed-loop sanity fits, minutes each) evenly over the
    collection, the k-th at index k * n / (number of heavy tests). pytest-xdist's ``worksteal``
    schedule (``addopts``) first hands each worker an equal contiguous share, so under ``-n 2``
    each fit starts first on its own worker; the default ``load`` schedule gave both to one worker,
    which then ran alone for the last 12 of the suite's 21 minutes."""
    heavy = [item for item in items if item.get_closest_marker("heavy") is not None]
    if not heavy:
        return
    rest = [item for item in items if item.get_closest_marker("heavy") is None]
    n = len(items)
    slots = {k * n // len(heavy): item for k, item in enumerate(heavy)}
    others = iter(rest)
    items[:] = [slots[i] if i in slots else next(others) for i in range(n)]
