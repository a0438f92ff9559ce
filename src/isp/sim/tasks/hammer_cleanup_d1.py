"""MimicGen's HammerCleanup D1, rebuilt asset-free on robosuite 1.5: open a drawer, put the hammer in,
close the drawer. A :class:`isp.sim.tasks.cabinet.CabinetTask` (the drawer cabinet as a fixed body whose pose
is episode task state; arena, samplers, pose sensors, reward from the tabletop base).

Objects (primitive geoms only; sizes are half-lengths in metres):

* hammer: robosuite's :class:`HammerObject` with MimicGen's arguments (box handle of half width
  0.012 and length in [0.045, 0.05], head density ratio 1). Its sizes, density and friction are
  drawn once from the environment's generator when the model is built (seeded by ``seed=``, so
  every process builds the same hammer); which way its head faces is drawn at every reset.
* cabinet: MimicGen's drawer cabinet rebuilt from boxes (:class:`isp.sim.tasks.cabinet.CabinetObject`).

Scene (MimicGen's): table 0.8 x 0.8 x 0.05 at (-0.2, 0, 0.9), table friction (0.6, 0.005, 1e-4).
Initial state of D1 (uniform, relative to the table offset): the hammer at x in [-0.2, 0.2], y in
[-0.25, -0.13], 0.02 m above the table, turned in [0, 2 pi) about its lying axis; the cabinet at x
in [0, 0.2], y in [0.2, 0.3] with yaw in [-pi/6, pi/6], its base at height 0.905, drawer closed.
Success (MimicGen's): the hammer touches the drawer's bottom plate and the drawer is closed (slide
joint above -0.01 m).
"""

from __future__ import annotations

import numpy as np
from robosuite.models.objects import HammerObject, MujocoObject

from isp.sim.tasks.cabinet import CabinetObject, CabinetTask
from isp.sim.tasks.tabletop import Placement


class HammerCleanup_D1(CabinetTask):
    """Open the drawer, put the hammer in, close the drawer (MimicGen's HammerCleanup D1)."""

    TABLE_FULL_SIZE = (0.8, 0.8, 0.05)
    TABLE_OFFSET = (-0.2, 0.0, 0.9)
    TABLE_FRICTION = (0.6, 0.005, 0.0001)
    GRIPPER_TARGETS = ("hammer",)
    CABINET_Z = 0.905

    def make_objects(self) -> dict[str, MujocoObject]:
        self.hammer = HammerObject(
            name="hammer",
            handle_length=(0.045, 0.05),
            handle_radius=(0.012, 0.012),
            head_density_ratio=1.0,
            rng=self.rng,
        )
        self.cabinet = CabinetObject("CabinetObject")
        return {"hammer": self.hammer, "cabinet": self.cabinet}

    def placements(self) -> dict[str, Placement]:
        # the hammer lies on its side in its init_quat: a turn about the sampler's y turns it on the table
        return {
            "hammer": Placement(x=(-0.2, 0.2), y=(-0.25, -0.13), rotation=(0.0, 2 * np.pi), z_offset=0.02, axis="y"),
            "cabinet": Placement(x=(0.0, 0.2), y=(0.2, 0.3), rotation=(-np.pi / 6, np.pi / 6), z_offset=0.03),
        }

    def _setup_references(self) -> None:
        super()._setup_references()
        self.hammer_body_id = self.obj_body_id["hammer"]

    # ------------------------------------------------------------------ task
    def hammer_in_drawer(self) -> bool:
        return bool(self.check_contact(self.cabinet.bottom_geom, self.hammer))

    def _check_success(self) -> bool:
        """The hammer touches the drawer's bottom plate and the drawer is closed."""
        return self.hammer_in_drawer() and self.drawer_closed()
