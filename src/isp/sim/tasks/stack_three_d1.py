"""Stack Three D1 (MimicGen): Stack D1 with a third (blue) cube to put on top."""

from __future__ import annotations

import numpy as np
from robosuite.models.objects import BoxObject
from robosuite.utils.mjcf_utils import CustomMaterial
from robosuite.utils.observables import Observable, sensor
from robosuite.utils.transform_utils import convert_quat

from isp.sim.tasks.stack_d1 import Stack_D1


class StackThree_D1(Stack_D1):
    """Stack A (red, 2 cm) on B (green, 2.5 cm), then C (blue, 2 cm) on A; all three in +-0.20 m."""

    def _load_model(self) -> None:
        super()._load_model()
        tex = {"type": "cube"}
        mat = {"texrepeat": "1 1", "specular": "0.4", "shininess": "0.1"}
        bluewood = CustomMaterial(
            texture="WoodBlue", tex_name="bluewood", mat_name="bluewood_mat", tex_attrib=tex, mat_attrib=mat
        )
        self.cubeC = BoxObject(
            name="cubeC", size_min=[0.02] * 3, size_max=[0.02] * 3, rgba=[0, 0, 1, 1], material=bluewood
        )
        self.placement_initializer.add_objects(self.cubeC)
        self.model.merge_objects([self.cubeC])

    def _setup_references(self) -> None:
        super()._setup_references()
        self.cubeC_body_id = self.sim.model.body_name2id(self.cubeC.root_body)

    def _setup_observables(self):
        observables = super()._setup_observables()
        if self.use_object_obs:

            @sensor(modality="object")
            def cubeC_pos(obs_cache):
                return np.array(self.sim.data.body_xpos[self.cubeC_body_id])

            @sensor(modality="object")
            def cubeC_quat(obs_cache):
                return convert_quat(np.array(self.sim.data.body_xquat[self.cubeC_body_id]), to="xyzw")

            for s in (cubeC_pos, cubeC_quat):
                observables[s.__name__] = Observable(name=s.__name__, sensor=s, sampling_rate=self.control_freq)
        return observables

    def reward(self, action=None) -> float:
        return float(self._check_success()) * (self.reward_scale or 1.0)

    def _check_success(self) -> bool:
        """A on B and C on A, neither grasped, C above the table by 8 cm."""
        gripper = self.robots[0].gripper
        a_ok = (
            not self._check_grasp(gripper=gripper, object_geoms=self.cubeA)
            and self._check_cubeA_lifted()
            and self.check_contact(self.cubeA, self.cubeB)
        )
        c_ok = (
            not self._check_grasp(gripper=gripper, object_geoms=self.cubeC)
            and self.sim.data.body_xpos[self.cubeC_body_id][2] > self.table_offset[2] + 0.08
            and self.check_contact(self.cubeC, self.cubeA)
        )
        return bool(a_ok and c_ok)
