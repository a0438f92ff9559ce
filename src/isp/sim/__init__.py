"""Simulated eye-in-hand tasks on robosuite, scripted experts, demo generation and evaluation.

Public entry points (imported on first use, so ``import isp.sim`` stays light):
``make_env``, ``make_env_from_args``, ``SimEnv``, ``TASKS``, ``make_expert``, ``generate``,
``evaluate``, ``EvalResult``, ``convert_to_absolute``.
"""

from __future__ import annotations

import importlib
import logging
from typing import Any

# robosuite warns on import about optional extras this project does not use (a private macro file,
# robosuite_models, mink IK); keep its errors, drop the noise from every `isp` command's output.
logging.getLogger("robosuite_logs").addFilter(lambda record: record.levelno >= logging.ERROR)

_EXPORTS = {
    "make_env": "isp.sim.env",
    "make_env_from_args": "isp.sim.env",
    "SimEnv": "isp.sim.env",
    "to_env_action": "isp.sim.env",
    "from_env_action": "isp.sim.env",
    "TASKS": "isp.sim.tasks",
    "make_expert": "isp.sim.experts",
    "generate": "isp.sim.generate",
    "evaluate": "isp.sim.evaluate",
    "EvalResult": "isp.sim.evaluate",
    "EpisodeResult": "isp.sim.evaluate",
    "convert_to_absolute": "isp.sim.convert",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'isp.sim' has no attribute {name!r}")
