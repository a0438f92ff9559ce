"""Image-to-Sphere Policy (ISP): SO(3)-equivariant diffusion policies from one eye-in-hand camera.

The policy API (``make_policy``, ``load_policy``, ...) is imported on first use, so that light
parts of the package (``isp.client`` on a robot computer, ``isp.sim``, ``isp.data``) do not pull
in torch.
"""

from __future__ import annotations

import importlib
from typing import Any

from isp import _moved

_moved.install()  # old module paths import (with a warning) or say where their parts went

__version__ = "0.1.0"
_POLICY_API = ("Policy", "load_policy", "make_policy", "policy_names")
__all__ = [*_POLICY_API, "__version__"]


def __getattr__(name: str) -> Any:
    if name in _POLICY_API:
        return getattr(importlib.import_module("isp.policies.base"), name)
    raise AttributeError(f"module 'isp' has no attribute {name!r}")
