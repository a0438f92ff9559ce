"""MimicGen's MugCleanup D1, rebuilt asset-free on robosuite 1.5: open the drawer, put the mug in upright,
close the drawer. A :class:`isp.sim.tasks.cabinet.CabinetTask` (the drawer cabinet as a fixed body whose pose
is episode task state; arena, samplers, pose sensors, reward from the tabletop base).

Objects (primitive geoms only; sizes are half-lengths in metres):

* mug (``cleanup_object``, free, robosuite's ceramic texture): MimicGen's ShapeNet mug 3143a4ac at scale
  0.8 measures about 0.056 across its body and 0.064 high; here a cylinder of radius 0.028 and half
  height 0.032 with a dark disc on top (visual only: the opening) and a box handle (two stubs and a
  bar) on the mug's +x side reaching 0.043 from its axis; density 100 and friction (1, 1, 1) (MimicGen's),
  condim 4 (a cylinder held between two pads touches each at one point: without torsional friction it
  swings about the finger axis).
* cabinet (``DrawerObject``): MimicGen's drawer cabinet rebuilt from boxes
  (:class:`isp.sim.tasks.cabinet.CabinetObject`, the one of HammerCleanup).

Scene (MimicGen's): table 0.8 x 0.8 x 0.05 at (0, 0, 0.8), friction (1, 0.005, 1e-4). Initial state
of D1 (uniform, relative to the table top): the cabinet at x in [-0.15, 0.05], y in [0.25, 0.35],
yaw in [-pi/6, pi/6], its base at height 0.805, drawer closed; the mug upright at x in [-0.25, 0.15],
y in [-0.3, -0.15], yaw in [0, 2 pi).

Success (MimicGen's): the mug touches the drawer's bottom plate, stands upright (its z axis within
1 - cos = 1e-3 of vertical, about 2.6 degrees) and the drawer is closed (slide joint above -0.01 m).

Deliberate differences from MimicGen: a solid cylinder with a square handle instead of the hollow
ShapeNet mesh (a cup of thin wall boxes let the closing fingers squeeze in between its boxes and drop
it; nothing in the task puts anything into the mug), so it weighs 16 g, with condim 4; robosuite's
default contact parameters instead of MimicGen's stiff solref 0.001 for the mug; the cabinet's
observations are named ``cabinet_pos`` / ``cabinet_quat`` (MimicGen: ``drawer_pos`` / ``drawer_quat``),
as in HammerCleanup.
"""

from __future__ import annotations

import numpy as np
from robosuite.models.objects import CompositeObject, MujocoObject

from isp.sim.tasks.cabinet import CabinetObject, CabinetTask
from isp.sim.tasks.tabletop import Placement, textured

MUG_RADIUS, MUG_WALL, MUG_HALF_HEIGHT = 0.028, 0.003, 0.032
HANDLE_REACH = 0.043  # m from the mug's axis to the handle bar's outer face (along the mug's +x)
HANDLE_HALF_THICKNESS = 0.004
HANDLE_SPAN = 0.015  # m above and below the mug's centre: the stubs
MUG_DENSITY = 100.0
MUG_FRICTION = (1.0, 1.0, 1.0)  # MimicGen's; with condim 4 the torsional term holds the grasped mug
MUG_CONDIM = 4
UPRIGHT_WITHIN = 1e-3  # 1 - (mug z axis . world z)


class MugObject(CompositeObject):
    """A cylinder with a dark disc on top (seen as the mug's opening) and a handle on its +x side (see
    the module docstring). Its origin is the cylinder's centre (the bounding box is square about the axis)."""

    def __init__(self, name: str = "cleanup_object"):
        ceramic = textured("Ceramic", "mug")
        dark = textured("WoodDark", "mug_inside")
        identity = (1.0, 0.0, 0.0, 0.0)
        stub_half = (HANDLE_REACH - MUG_RADIUS) / 2 + HANDLE_HALF_THICKNESS
        # (name, type, size, position, material, kind)
        geoms = [
            ("body", "cylinder", (MUG_RADIUS, MUG_HALF_HEIGHT), (0.0, 0.0, 0.0), ceramic, "all"),
            ("inside", "cylinder", (MUG_RADIUS - MUG_WALL, 0.0005), (0.0, 0.0, MUG_HALF_HEIGHT), dark, "visual"),
            (
                "handle_top",
                "box",
                (stub_half, HANDLE_HALF_THICKNESS, HANDLE_HALF_THICKNESS),
                (HANDLE_REACH - stub_half, 0.0, HANDLE_SPAN),
                ceramic,
                "all",
            ),
            (
                "handle_bottom",
                "box",
                (stub_half, HANDLE_HALF_THICKNESS, HANDLE_HALF_THICKNESS),
                (HANDLE_REACH - stub_half, 0.0, -HANDLE_SPAN),
                ceramic,
                "all",
            ),
            (
                "handle_bar",
                "box",
                (HANDLE_HALF_THICKNESS, HANDLE_HALF_THICKNESS, HANDLE_SPAN + HANDLE_HALF_THICKNESS),
                (HANDLE_REACH - HANDLE_HALF_THICKNESS, 0.0, 0.0),
                ceramic,
                "all",
            ),
        ]
        super().__init__(
            name=name,
            total_size=(HANDLE_REACH, HANDLE_REACH, MUG_HALF_HEIGHT),
            geom_types=[g[1] for g in geoms],
            geom_sizes=[g[2] for g in geoms],
            geom_locations=[g[3] for g in geoms],
            geom_quats=[identity] * len(geoms),
            geom_names=[g[0] for g in geoms],
            geom_materials=[g[4].mat_attrib["name"] for g in geoms],
            geom_frictions=[MUG_FRICTION] * len(geoms),
            geom_condims=[MUG_CONDIM] * len(geoms),
            density=MUG_DENSITY,
            locations_relative_to_center=True,
            obj_types=[g[5] for g in geoms],
        )
        for material in (ceramic, dark):
            self.append_material(material)


class MugCleanup_D1(CabinetTask):
    """Open the drawer, put the mug in upright, close the drawer (MimicGen's MugCleanup D1)."""

    TABLE_FULL_SIZE = (0.8, 0.8, 0.05)
    TABLE_OFFSET = (0.0, 0.0, 0.8)
    TABLE_FRICTION = (1.0, 5e-3, 1e-4)
    GRIPPER_TARGETS = ("object",)
    CABINET_Z = 0.805

    def make_objects(self) -> dict[str, MujocoObject]:
        self.cleanup_object = MugObject("cleanup_object")
        self.cabinet = CabinetObject("DrawerObject")
        return {"object": self.cleanup_object, "cabinet": self.cabinet}

    def placements(self) -> dict[str, Placement]:
        return {
            "cabinet": Placement(x=(-0.15, 0.05), y=(0.25, 0.35), rotation=(-np.pi / 6, np.pi / 6), z_offset=0.03),
            "object": Placement(x=(-0.25, 0.15), y=(-0.3, -0.15), rotation=(0.0, 2 * np.pi)),
        }

    def _setup_references(self) -> None:
        super()._setup_references()
        self.mug_body_id = self.obj_body_id["object"]

    # ------------------------------------------------------------------ task
    def mug_in_drawer(self) -> bool:
        return bool(self.check_contact(self.cabinet.bottom_geom, self.cleanup_object))

    def mug_upright(self) -> bool:
        z_axis = np.array(self.sim.data.body_xmat[self.mug_body_id]).reshape(3, 3)[:, 2]
        return bool(1.0 - z_axis[2] < UPRIGHT_WITHIN)

    def _check_success(self) -> bool:
        """The mug touches the drawer's bottom plate, stands upright, and the drawer is closed."""
        return self.mug_in_drawer() and self.mug_upright() and self.drawer_closed()
