"""Pick Place D0 (MimicGen): robosuite's PickPlace with all four objects, z-rotated at the start."""

from __future__ import annotations

from typing import Any

import numpy as np
from robosuite.environments.manipulation.pick_place import PickPlace

from isp.errors import ConfigError


class PickPlace_D0(PickPlace):
    """PickPlace with all four objects, each z-rotated in [0, pi/2] at the start (MimicGen D0)."""

    def __init__(self, **kwargs: Any):
        if "z_rotation" in kwargs:
            raise ConfigError("PickPlace_D0 fixes z_rotation to (0, pi/2)")
        super().__init__(z_rotation=(0.0, np.pi / 2), **kwargs)
