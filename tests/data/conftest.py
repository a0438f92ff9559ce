"""Small robomimic files written by the tests themselves (no downloads)."""

from __future__ import annotations

import itertools
from collections.abc import Callable
from pathlib import Path

import pytest

from isp.data.synthetic import write_robomimic_file

_counter = itertools.count()


@pytest.fixture
def make_file(tmp_path: Path) -> Callable[..., Path]:
    """``make_file(**kwargs)`` -> path of a fresh synthetic file (small images and demos by default)."""

    def make(**kwargs) -> Path:
        kwargs.setdefault("n_demos", 4)
        kwargs.setdefault("length", (20, 30))
        kwargs.setdefault("image_size", 12)
        return write_robomimic_file(tmp_path / f"file{next(_counter)}.hdf5", **kwargs)

    return make
