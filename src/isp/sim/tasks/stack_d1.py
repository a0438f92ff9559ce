"""Stack D1 (MimicGen): red cube A onto green cube B, both uniform in +-0.20 m with any z-rotation."""

from __future__ import annotations

from typing import Any

import numpy as np
from robosuite.environments.manipulation.stack import Stack
from robosuite.utils.placement_samplers import UniformRandomSampler

from isp.errors import ConfigError

TABLE_TOP = np.array((0.0, 0.0, 0.8))


def _cube_sampler(half_range: float, rotation: tuple[float, float], z_offset: float = 0.01) -> UniformRandomSampler:
    """Every cube uniform in [-half_range, half_range]^2 about the table centre, z-rotation in ``rotation``."""
    return UniformRandomSampler(
        name="ObjectSampler",
        x_range=(-half_range, half_range),
        y_range=(-half_range, half_range),
        rotation=rotation,
        rotation_axis="z",
        ensure_object_boundary_in_range=False,
        ensure_valid_placement=True,
        reference_pos=TABLE_TOP,
        z_offset=z_offset,
    )


class Stack_D1(Stack):
    """Stack (red cube A on green cube B), both cubes uniform in +-0.20 m with any z-rotation."""

    def __init__(self, **kwargs: Any):
        if "placement_initializer" in kwargs:
            raise ConfigError("Stack_D1 defines its own placement initializer")
        super().__init__(placement_initializer=_cube_sampler(0.20, (0.0, 2 * np.pi)), **kwargs)

    def _check_cubeA_lifted(self, margin: float = 0.04) -> bool:
        return bool(self.sim.data.body_xpos[self.cubeA_body_id][2] > self.table_offset[2] + margin)

    def _check_success(self) -> bool:
        """A lifted, touching B and not grasped (MimicGen's stacking test)."""
        grasping = self._check_grasp(gripper=self.robots[0].gripper, object_geoms=self.cubeA)
        return (not grasping) and self._check_cubeA_lifted() and self.check_contact(self.cubeA, self.cubeB)
