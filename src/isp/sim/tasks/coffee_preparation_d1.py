"""MimicGen's CoffeePreparation D1, rebuilt asset-free on robosuite 1.5: put the mug on the coffee
machine's base, open the lid, take the pod out of the drawer, put it into the holder, close the lid.
A :class:`isp.sim.tasks.cabinet.CabinetTask` (the drawer cabinet as a fixed body whose pose is episode task
state) with the coffee machine's parts of :class:`isp.sim.tasks.coffee_d2.CoffeeMachineTask`.

Objects (primitive geoms only; sizes are half-lengths in metres):

* coffee machine (``coffee_machine``, free): Coffee D2's (:class:`isp.sim.tasks.coffee_d2.CoffeeMachineObject`:
  body, base plate, pod holder, lid on a hinge along the machine's x axis with range [0, 2 pi / 3],
  damping 0.005), without a cup on its base as in MimicGen, the base plate lengthened (see below).
* coffee pod (``coffee_pod``, free): Coffee D2's stepped cylinder.
* mug (``mug``, free): MugCleanup's (:class:`isp.sim.tasks.mug_cleanup_d1.MugObject`), see below.
* cabinet (``CabinetObject``): MimicGen's long drawer cabinet rebuilt from boxes
  (:class:`isp.sim.tasks.cabinet.LongCabinetObject`; drawer slide range [-1, 0] m, damping 100).

Scene (MimicGen's): table 0.8 x 0.8 x 0.05 at (0, 0, 0.8), friction (1, 0.005, 1e-4). Initial state
of D1 (uniform, relative to the table top): the cabinet fixed at (0.15, -0.35) turned by pi (its drawer
opens towards +y), its base at height 0.805, drawer closed; the machine at x in [-0.25, -0.15], y in
[-0.30, -0.25], yaw in [-pi/6, pi/6], on the table, lid closed (hinge 0); the mug upright at x in
[-0.15, 0.20], y in [0.05, 0.25], yaw in [0, 2 pi); the pod upright in the drawer, 1 mm above the
drawer's bottom plate, at x in [-0.03, 0.03], y in [-0.05, 0.03] in the plate's frame (turned with
the cabinet). The cabinet is a fixed body: its pose is the task state ``cabinet_pose``.

Success (MimicGen's): Coffee's (the lid closed, hinge below 15 degrees, and the pod in the holder)
and the mug upright (its z axis within 1 - cos = 1e-3 of vertical) touching the machine's base plate.
MimicGen's stages: grasp the mug, put it on the base, open the lid and the drawer, grasp the pod,
insert it and close the lid.

Deliberate differences from MimicGen: primitive geoms instead of its meshes (Coffee D2's and
MugCleanup D1's differences apply); the mug is MugCleanup's (MimicGen's mug mesh at scale 0.8, a solid
cylinder of radius 0.028) instead of the same mesh at scale 1.0 (a 7 cm solid cylinder would leave the
open fingers 5 mm on each side); the mug starts on the table instead of 2 cm above it; the base plate
is 0.08 m longer towards the front (0.042 x 0.09 x 0.005, front edge 0.2305 m in front of the machine's
centre), so the mug can stand on it in front of the pod holder: the holder's underside is only 0.146 m
above the table, below the top of a downward hand that holds a mug on the plate; the cabinet's
observations are named ``cabinet_pos`` / ``cabinet_quat`` and the drawer's ``drawer_joint_pos``
(MimicGen: ``drawer_pos`` / ``drawer_quat`` / ``drawer_joint_angle``), as in HammerCleanup.
"""

from __future__ import annotations

import numpy as np
from robosuite.models.objects import MujocoObject

from isp.sim.tasks.cabinet import CabinetTask, LongCabinetObject
from isp.sim.tasks.coffee_d2 import POD_HALF_HEIGHT, CoffeeMachineObject, CoffeeMachineTask, CoffeePodObject
from isp.sim.tasks.mug_cleanup_d1 import UPRIGHT_WITHIN, MugObject
from isp.sim.tasks.tabletop import Placement

BASE_FRONT = 0.08  # m the base plate is lengthened by, towards the machine's +y
POD_X, POD_Y = (-0.03, 0.03), (-0.05, 0.03)  # pod range about the drawer's bottom plate (plate frame)
POD_LIFT = 0.001  # m above the plate when placed


class CoffeePreparation_D1(CoffeeMachineTask, CabinetTask):
    """Mug onto the machine's base, pod from the drawer into the holder, lid closed (MimicGen's
    CoffeePreparation D1; see the module docstring)."""

    TABLE_FULL_SIZE = (0.8, 0.8, 0.05)
    TABLE_OFFSET = (0.0, 0.0, 0.8)
    TABLE_FRICTION = (1.0, 5e-3, 1e-4)
    GRIPPER_TARGETS = ("coffee_pod", "mug")
    CABINET_Z = 0.805

    def make_objects(self) -> dict[str, MujocoObject]:
        self.coffee_pod = CoffeePodObject("coffee_pod")
        self.coffee_machine = CoffeeMachineObject("coffee_machine", base_front=BASE_FRONT)
        self.mug = MugObject("mug")
        self.cabinet = LongCabinetObject("CabinetObject")
        return {
            "coffee_pod": self.coffee_pod,
            "coffee_machine": self.coffee_machine,
            "mug": self.mug,
            "cabinet": self.cabinet,
        }

    def placements(self) -> dict[str, Placement]:
        # MimicGen's order: the cabinet, the machine, the mug (the pod goes into the drawer afterwards)
        return {
            "cabinet": Placement(x=(0.15, 0.15), y=(-0.35, -0.35), rotation=(np.pi, np.pi), z_offset=0.03),
            "coffee_machine": Placement(x=(-0.25, -0.15), y=(-0.30, -0.25), rotation=(-np.pi / 6, np.pi / 6)),
            "mug": Placement(x=(-0.15, 0.20), y=(0.05, 0.25), rotation=(0.0, 2 * np.pi)),
        }

    def _setup_references(self) -> None:
        super()._setup_references()
        model = self.sim.model
        self.mug_body_id = self.obj_body_id["mug"]
        self.drawer_bottom_geom_id = model.geom_name2id(self.cabinet.bottom_geom)

    def _reset_internal(self) -> None:
        """Stock placement, lid and drawer closed, then the pod into the drawer."""
        super()._reset_internal()
        self.set_hinge(0.0)
        self.sim.data.qpos[self.drawer_qpos_addr] = 0.0
        self.sim.forward()
        if self.deterministic_reset:
            return
        yaw = self.cabinet_pose[3]
        c, s = np.cos(yaw), np.sin(yaw)
        local = np.array([self.rng.uniform(*POD_X), self.rng.uniform(*POD_Y)])
        plate = np.array(self.sim.data.geom_xpos[self.drawer_bottom_geom_id])
        top = plate[2] + self.sim.model.geom_size[self.drawer_bottom_geom_id][2]
        pos = [
            plate[0] + c * local[0] - s * local[1],
            plate[1] + s * local[0] + c * local[1],
            top + POD_HALF_HEIGHT + POD_LIFT,
        ]
        quat = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        self.sim.data.set_joint_qpos(self.coffee_pod.joints[0], np.concatenate([pos, quat]))
        self.sim.forward()

    # ------------------------------------------------------------------ task
    def mug_upright(self) -> bool:
        z_axis = np.array(self.sim.data.body_xmat[self.mug_body_id]).reshape(3, 3)[:, 2]
        return bool(1.0 - z_axis[2] < UPRIGHT_WITHIN)

    def mug_on_machine(self) -> bool:
        """MimicGen's mug check: upright and touching the machine's base plate."""
        return self.mug_upright() and bool(self.check_contact(self.coffee_machine.base_geom, self.mug))

    def _check_success(self) -> bool:
        """The lid closed, the pod in the holder and the mug upright on the machine's base."""
        return self.lid_closed() and self.pod_in_holder() and self.mug_on_machine()
