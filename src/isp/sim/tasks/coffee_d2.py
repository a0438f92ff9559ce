"""MimicGen's Coffee D2, rebuilt asset-free on robosuite 1.5: put the pod into the coffee machine's pod
holder and close the lid. A :class:`isp.sim.tasks.tabletop.TabletopTask` (arena, samplers, pose sensors, reward)
with :class:`CoffeeMachineTask`, the machine's references, sensors and checks (shared with
CoffeePreparation, :mod:`isp.sim.tasks.coffee_preparation_d1`).

Objects (primitive geoms only; sizes are half-lengths in metres, in the machine frame: origin at
the centre of its bounding box 0.0865 x 0.1505 x 0.1105, the holder towards +y):

* coffee machine (``CoffeeMachineObject``, one free body as in MimicGen, about 8 kg): the body box
  0.0865 x 0.1005 x 0.1105 at y = -0.05 (MimicGen's mesh bounding box), the base plate
  0.042 x 0.05 x 0.005 in front of it on the table, a connector bar 0.01 x 0.01305 x 0.005 from the
  body's front face to the pod holder, and the pod holder: a cup of outer radius 0.0295, inner radius
  0.025 and half height 0.028, centred at (0, 0.1061, 0.0635), its floor (half height 0.005) 0.012 above
  its bottom (MimicGen's cup, with 16 wall boxes instead of 64). The lid (box 0.0295 x 0.044 x 0.0095,
  centred at (0, 0.1045, 0.106) when closed) turns on a hinge along the machine's x axis at its back edge
  (y = 0.0605): range [0, 2 pi / 3] rad, 0 = closed, damping 0.005 (MimicGen's).
* coffee pod (``coffee_pod``, free): MimicGen's pod is a mesh with a bounding box of half size
  0.0243 x 0.0243 x 0.0231; here a stepped cylinder of the same height, a rim of radius 0.0225 over
  the top 16 mm on a body of radius 0.019, density 100.

Scene (MimicGen's): table 0.8 x 0.8 x 0.05 at (0, 0, 0.8), friction (1, 0.005, 1e-4). Initial state
of D2 (uniform, relative to the table top): the machine at x in [-0.05, 0.05], y in [0.1, 0.2], yaw
in [2 pi/3, 7 pi/6] (the holder faces the pod and the robot), on the table; the pod upright at x in
[-0.2, 0.05], y in [-0.3, -0.17], yaw 0; the lid open at 2 pi / 3. Both objects are free bodies, so
the whole episode state is in the MuJoCo state.

Success (MimicGen's): the lid closed (hinge below 15 degrees) and the pod in the holder: its centre
within (holder outer radius - pod radius) of the holder's axis horizontally, its bottom above the
holder's bottom and its top below the lid's bottom face.

Deliberate differences from MimicGen: boxes and cylinders instead of its meshes (the pod's radius is
0.0225 instead of 0.0243 and it is stepped, so that a cylinder fits the 0.025 holder with 2.5 mm
play; MimicGen's mesh pod tapers); the machine's parts take robosuite's default contact parameters
and the table's friction instead of MimicGen's stiff solref 0.001 and friction (0.95, 0.3, 0.1); no
decorative cup on the machine's base.
"""

from __future__ import annotations

import numpy as np
from robosuite.models.objects import CompositeBodyObject, CompositeObject, MujocoObject
from robosuite.utils.mjcf_utils import CustomMaterial
from robosuite.utils.observables import sensor

from isp.sim.tasks.tabletop import Placement, TabletopTask, composite, textured

BODY_HALF, BODY_POS = (0.0865, 0.1005, 0.1105), (0.0, -0.05, 0.0)
BASE_HALF, BASE_POS = (0.042, 0.05, 0.005), (0.0, 0.1005, -0.1055)
CONNECTOR_HALF, CONNECTOR_POS = (0.01, 0.01305, 0.005), (0.0, 0.06355, 0.0865)
MACHINE_HALF = (0.0865, 0.1505, 0.1105)
HOLDER_POS = (0.0, 0.1061, 0.0635)
HOLDER_OUTER, HOLDER_INNER, HOLDER_HALF_HEIGHT = 0.0295, 0.025, 0.028
HOLDER_FLOOR_HALF, HOLDER_FLOOR_Z = 0.005, -0.021  # floor cylinder (holder frame), top at -0.016
HOLDER_WALLS = 16
LID_HALF, LID_POS = (0.0295, 0.044, 0.0095), (0.0, 0.1045, 0.106)
LID_RANGE = (0.0, 2 * np.pi / 3)
LID_DAMPING = 0.005
LID_OPEN = 2 * np.pi / 3  # hinge angle at every reset
LID_CLOSED_BELOW = np.radians(15.0)
MACHINE_DENSITY = 1000.0
POD_HALF_HEIGHT = 0.0231
POD_RIM_RADIUS, POD_RIM_BOTTOM = 0.0225, 0.0231 - 0.016  # rim from here (pod frame) to the top
POD_BODY_RADIUS = 0.019
POD_DENSITY = 100.0


def _z_turn(angle: float) -> tuple[float, float, float, float]:
    return (float(np.cos(angle / 2)), 0.0, 0.0, float(np.sin(angle / 2)))


class PodHolderObject(CompositeObject):
    """An open cup: ``HOLDER_WALLS`` wall boxes around a floor cylinder (see the module docstring)."""

    def __init__(self, name: str, material: CustomMaterial):
        identity = (1.0, 0.0, 0.0, 0.0)
        thickness = (HOLDER_OUTER - HOLDER_INNER) / 2
        width = HOLDER_OUTER * np.tan(np.pi / HOLDER_WALLS)
        radius = HOLDER_INNER + thickness
        geoms = [
            (
                f"wall_{k}",
                "box",
                (thickness, width, HOLDER_HALF_HEIGHT),
                (radius * np.cos(angle), radius * np.sin(angle), 0.0),
                _z_turn(angle),
                material,
            )
            for k, angle in enumerate(2 * np.pi * np.arange(HOLDER_WALLS) / HOLDER_WALLS)
        ]
        geoms.append(
            ("floor", "cylinder", (HOLDER_INNER, HOLDER_FLOOR_HALF), (0.0, 0.0, HOLDER_FLOOR_Z), identity, material)
        )
        super().__init__(
            name=name,
            total_size=(HOLDER_OUTER, HOLDER_OUTER, HOLDER_HALF_HEIGHT),
            geom_types=[g[1] for g in geoms],
            geom_sizes=[g[2] for g in geoms],
            geom_locations=[g[3] for g in geoms],
            geom_quats=[g[4] for g in geoms],
            geom_names=[g[0] for g in geoms],
            geom_materials=[material.mat_attrib["name"]] * len(geoms),
            density=MACHINE_DENSITY,
            locations_relative_to_center=True,
            joints=None,
        )
        self.append_material(material)


class CoffeeMachineObject(CompositeBodyObject):
    """A box coffee machine with a pod holder and a hinged lid, on one free joint.

    ``base_front`` (m) lengthens the base plate towards the machine's +y (its footprint for the
    placement sampler stays MimicGen's)."""

    def __init__(self, name: str = "coffee_machine", base_front: float = 0.0):
        identity = (1.0, 0.0, 0.0, 0.0)
        dark, silver = textured("Metal", "machine_body"), textured("SteelBrushed", "machine_lid")
        red = textured("WoodRed", "pod_holder")
        base_half = (BASE_HALF[0], BASE_HALF[1] + base_front / 2, BASE_HALF[2])
        base_pos = (BASE_POS[0], BASE_POS[1] + base_front / 2, BASE_POS[2])
        housing = composite(
            "housing",
            [
                ("body", "box", BODY_HALF, BODY_POS, identity, dark),
                ("base", "box", base_half, base_pos, identity, dark),
                ("connector", "box", CONNECTOR_HALF, CONNECTOR_POS, identity, silver),
            ],
            half=MACHINE_HALF,
            density=MACHINE_DENSITY,
        )
        lid = composite(
            "lid", [("lid", "box", LID_HALF, (0.0, 0.0, 0.0), identity, silver)], half=LID_HALF, density=MACHINE_DENSITY
        )
        holder = PodHolderObject("pod_holder", red)
        hinge = {
            "name": "hinge",
            "type": "hinge",
            "axis": "1 0 0",
            "pos": f"0 {-LID_HALF[1]} 0",
            "limited": "true",
            "range": f"{LID_RANGE[0]} {LID_RANGE[1]}",
            "damping": str(LID_DAMPING),
        }
        super().__init__(
            name=name,
            objects=[housing, lid, holder],
            object_locations=[(0.0, 0.0, 0.0), LID_POS, HOLDER_POS],
            object_parents=[None, None, None],
            body_joints={lid.root_body: [hinge]},
        )

    @property
    def lid_body(self) -> str:
        return self.naming_prefix + "lid_root"

    @property
    def holder_body(self) -> str:
        return self.naming_prefix + "pod_holder_root"

    @property
    def hinge_joint(self) -> str:
        return self.naming_prefix + "hinge"

    @property
    def base_geom(self) -> str:
        """The base plate (where a mug stands)."""
        return self.naming_prefix + "housing_base"


class CoffeePodObject(CompositeObject):
    """A stepped cylinder: a rim over the top 16 mm on a narrower body (see the module docstring)."""

    def __init__(self, name: str = "coffee_pod"):
        material = textured("Ceramic", "coffee_pod")
        rim_half = (POD_HALF_HEIGHT - POD_RIM_BOTTOM) / 2
        body_half = (POD_RIM_BOTTOM + POD_HALF_HEIGHT) / 2
        geoms = [
            ("rim", (POD_RIM_RADIUS, rim_half), (0.0, 0.0, POD_HALF_HEIGHT - rim_half)),
            ("body", (POD_BODY_RADIUS, body_half), (0.0, 0.0, -POD_HALF_HEIGHT + body_half)),
        ]
        super().__init__(
            name=name,
            total_size=(POD_RIM_RADIUS, POD_RIM_RADIUS, POD_HALF_HEIGHT),
            geom_types=["cylinder"] * len(geoms),
            geom_sizes=[g[1] for g in geoms],
            geom_locations=[g[2] for g in geoms],
            geom_names=[g[0] for g in geoms],
            geom_materials=[material.mat_attrib["name"]] * len(geoms),
            density=POD_DENSITY,
            locations_relative_to_center=True,
        )
        self.append_material(material)


class CoffeeMachineTask:
    """The coffee machine and pod of a :class:`isp.sim.tasks.tabletop.TabletopTask` (mixed in before it):
    references, the ``coffee_pod_holder_pos`` / ``coffee_machine_lid_pos`` / ``hinge_angle`` sensors
    and MimicGen's lid and pod checks. The task's ``make_objects`` sets ``self.coffee_pod`` and
    ``self.coffee_machine`` and names them ``coffee_pod`` / ``coffee_machine``."""

    def _setup_references(self) -> None:
        super()._setup_references()
        model = self.sim.model
        self.pod_body_id = self.obj_body_id["coffee_pod"]
        self.machine_body_id = self.obj_body_id["coffee_machine"]
        self.holder_body_id = model.body_name2id(self.coffee_machine.holder_body)
        self.lid_body_id = model.body_name2id(self.coffee_machine.lid_body)
        self.hinge_qpos_addr = model.get_joint_qpos_addr(self.coffee_machine.hinge_joint)

    def extra_sensors(self) -> list:
        data = self.sim.data

        @sensor(modality="object")
        def coffee_pod_holder_pos(obs_cache):
            return np.array(data.body_xpos[self.holder_body_id])

        @sensor(modality="object")
        def coffee_machine_lid_pos(obs_cache):
            return np.array(data.body_xpos[self.lid_body_id])

        @sensor(modality="object")
        def hinge_angle(obs_cache):
            return np.array([self.hinge_angle])

        return super().extra_sensors() + [coffee_pod_holder_pos, coffee_machine_lid_pos, hinge_angle]

    @property
    def hinge_angle(self) -> float:
        """The lid's hinge (rad): 0 closed, 2 pi / 3 fully open."""
        return float(self.sim.data.qpos[self.hinge_qpos_addr])

    def set_hinge(self, angle: float) -> None:
        self.sim.data.qpos[self.hinge_qpos_addr] = angle

    def lid_closed(self) -> bool:
        return self.hinge_angle < LID_CLOSED_BELOW

    def pod_in_holder(self) -> bool:
        """MimicGen's test: the pod's centre within (holder radius - pod radius) of the holder's axis,
        its bottom above the holder's bottom and its top below the lid's bottom face."""
        data = self.sim.data
        pod, holder, lid = (
            np.array(data.body_xpos[b]) for b in (self.pod_body_id, self.holder_body_id, self.lid_body_id)
        )
        centred = np.linalg.norm(pod[:2] - holder[:2]) <= HOLDER_OUTER - POD_RIM_RADIUS
        above_bottom = pod[2] - POD_HALF_HEIGHT > holder[2] - HOLDER_HALF_HEIGHT
        below_lid = pod[2] + POD_HALF_HEIGHT < lid[2] - LID_HALF[2]
        return bool(centred and above_bottom and below_lid)


class Coffee_D2(CoffeeMachineTask, TabletopTask):
    """Put the pod into the machine's holder and close the lid (MimicGen's Coffee D2)."""

    TABLE_FULL_SIZE = (0.8, 0.8, 0.05)
    TABLE_OFFSET = (0.0, 0.0, 0.8)
    TABLE_FRICTION = (1.0, 5e-3, 1e-4)
    GRIPPER_TARGETS = ("coffee_pod",)

    def make_objects(self) -> dict[str, MujocoObject]:
        self.coffee_pod = CoffeePodObject("coffee_pod")
        self.coffee_machine = CoffeeMachineObject("coffee_machine")
        return {"coffee_pod": self.coffee_pod, "coffee_machine": self.coffee_machine}

    def placements(self) -> dict[str, Placement]:
        return {
            "coffee_machine": Placement(x=(-0.05, 0.05), y=(0.1, 0.2), rotation=(2 * np.pi / 3, 7 * np.pi / 6)),
            "coffee_pod": Placement(x=(-0.2, 0.05), y=(-0.3, -0.17), rotation=(0.0, 0.0)),
        }

    def _reset_internal(self) -> None:
        super()._reset_internal()
        self.set_hinge(LID_OPEN)
        self.sim.forward()

    def _check_success(self) -> bool:
        """The pod in the holder and the lid closed."""
        return self.lid_closed() and self.pod_in_holder()
