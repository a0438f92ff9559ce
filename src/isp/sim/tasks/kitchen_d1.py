"""MimicGen's Kitchen D1, rebuilt asset-free on robosuite 1.5: turn the stove on, put the pot on the
stove, put the bread into the pot, move the pot to the serving region, turn the stove off. A
:class:`isp.sim.tasks.tabletop.TabletopTask` (arena, samplers, pose sensors, reward) whose stove, switch and
serving region are fixed bodies with randomised poses (episode task state, as the cabinet of
:mod:`isp.sim.tasks.cabinet`).

Objects (primitive geoms only; sizes are half-lengths in metres; MimicGen's object names, so that its
contact checks name the same geoms):

* bread (``cube_bread``, free): a box 0.015 x 0.025 x 0.02, robosuite's bread texture, density 500.
* pot (``PotObject``, free): robosuite-task-zoo's pot from boxes (its origin at the bottom plate's
  middle): bottom plate ``PotObject_body_0`` 0.043 x 0.053 x 0.005 at z 0.0025, long walls
  0.057 x 0.007 x 0.035 at y = +-0.06, short walls 0.007 x 0.053 x 0.035 at x = +-0.05 (both at z 0.0325:
  0.07 high, the inside 0.086 x 0.106), and a handle 0.0275 x 0.007 x 0.01 on top of each long wall
  (y = +-0.06, z 0.077); brushed-steel texture, density 1000 (0.55 kg), the bottom's friction
  (5e-4, 5e-3, 1e-4), the rest (5e-3, 5e-3, 1e-4) (each contact takes the larger of its two geoms'
  frictions, so the table's 0.6 and the finger pads' 2 apply).
* stove (``Stove1``, fixed): a base box 0.095 x 0.095 x 0.02 and on it the burner plate
  ``Stove1_collision_burner`` 0.095 x 0.095 x 0.0005 (z 0.022), with a red disc (site
  ``Stove1_burner_on``, radius 0.0625) shown while the stove is on.
* switch (``Button1``, fixed): a base cylinder of radius 0.04, half height 0.02, and the switch on a
  hinge along the switch's x axis 0.03 above the base's centre (range [-0.3, 0.3] rad, damping 0.1,
  friction loss 0.1, MimicGen's inertial): a stem box 0.025 x 0.007 x 0.025 at z 0.05 under a pad, a
  disc of radius 0.0325 and half thickness 0.0125 at z 0.08 facing the switch's +-y. The stove is on
  while the hinge is at or above 0 (MimicGen's ``buttons_on``).
* serving region (``ServingRegionRed``, fixed): a red plate 0.07 x 0.10 x 0.001 at z 0.022, visual only.

Scene (MimicGen's): table 1.0 x 0.8 x 0.05 at (-0.2, 0, 0.9), friction (0.6, 0.005, 1e-4). Initial
state of D1 (uniform, relative to the table offset, in MimicGen's sampling order): the bread at
x in [-0.2, 0], y in [-0.25, -0.05], yaw in [-pi/2, pi/2], 0.01 m above the table; the pot at x in
[0.08, 0.18], y in [-0.2, -0.05], yaw in [-pi/6, pi/6], its bottom 7.5 mm above the table; the stove
at x in [0.06, 0.23], y in [0.095, 0.25], yaw 0, its origin at height 0.895; the switch at x in
[-0.2, 0.06], y in [0.05, 0.2], yaw pi, origin at 0.895, hinge at -0.3 (off); the serving region at
x = 0.345, y in [-0.2, -0.05], yaw 0, origin at 0.878. Footprint radii for the sampler's overlap test
are MimicGen's (stove 0.1, switch 0.04, serving region 0.123, pot 0.0212, bread 0.029). The three fixed
bodies' poses are the task state ``stove_pose`` / ``button_pose`` / ``serving_region_pose`` ([x, y,
z, yaw]), with ``stove_cooked`` (below), False at every reset.

Success (MimicGen's Kitchen_D0/D1 check): the pot's origin within 0.05 (x), 0.10 (y) and 0.05 (z) of
the serving region's, the stove off, the bread touching the pot, and ``stove_cooked``: latched the
first step at which the stove was on, the bread touched the pot and the pot's bottom plate touched
the burner plate (MimicGen's ``has_stove_turned_on_with_pot_and_object``). It needs the episode's
history, so it is task state: a replay starts from False as every episode does.
MimicGen's stages: turn the stove on (switch), grasp the pot, put it on the stove, grasp the bread,
put it into the pot (and grasp the pot), move the pot to the serving region, turn the stove off.

Deliberate differences from MimicGen: boxes and cylinders instead of its meshes (the burner plate is
the visible collision plate with a red disc while on, instead of an invisible plate under a mesh
burner whose red site shows); every geom of the pot has density 1000 (the task zoo's pot gives its
bottom plate no density of its own); the object observations are named after the
project's object names (``bread_pos``, ``pot_pos``, ``stove_pos``, ``button_pos``,
``serving_region_pos`` and ``gripper_to_bread_pos`` / ``gripper_to_pot_pos``, MimicGen: ``cube_bread_pos``,
``PotObject_pos``, ... and ``..._to_robot0_eef_pos``), plus ``button_joint_pos`` and ``stove_on``; no
force-torque history observations (``robot0_contact``, ``robot0_eef_force_norm``) and no
``world_pose_in_gripper``.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from robosuite.models.objects import BoxObject, CompositeBodyObject, CompositeObject, MujocoObject
from robosuite.utils.mjcf_utils import CustomMaterial, find_elements, new_element
from robosuite.utils.observables import sensor

from isp.errors import ConfigError
from isp.sim.tasks.tabletop import (
    Placement,
    TabletopTask,
    add_materials,
    composite_kwargs,
    set_yaw_pose,
    textured,
    yaw_pose,
)

IDENTITY = (1.0, 0.0, 0.0, 0.0)
_ALONG_Y = (float(np.cos(np.pi / 4)), float(np.sin(np.pi / 4)), 0.0, 0.0)  # cylinder axis z -> y

BREAD_HALF = (0.015, 0.025, 0.02)
BREAD_DENSITY = 500.0
# the pot (its frame: origin at the bottom plate's middle, z up): (name, half size, position)
POT_BOXES = (
    ("body_0", (0.043, 0.053, 0.005), (0.0, 0.0, 0.0025)),
    ("body_1", (0.057, 0.007, 0.035), (0.0, -0.06, 0.0325)),
    ("body_2", (0.057, 0.007, 0.035), (0.0, 0.06, 0.0325)),
    ("body_3", (0.007, 0.053, 0.035), (0.05, 0.0, 0.0325)),
    ("body_4", (0.007, 0.053, 0.035), (-0.05, 0.0, 0.0325)),
    ("handle_left_1", (0.0275, 0.007, 0.01), (0.0, 0.06, 0.077)),
    ("handle_right_1", (0.0275, 0.007, 0.01), (0.0, -0.06, 0.077)),
)
POT_HANDLE_Y, POT_HANDLE_Z = 0.06, 0.077
POT_HANDLE_HALF = (0.0275, 0.007, 0.01)
POT_BOTTOM = -0.0025  # the bottom plate's underside, pot frame
POT_WALL_TOP = 0.0675
POT_INNER_HALF = (0.043, 0.053)
POT_DENSITY = 1000.0
POT_BOTTOM_FRICTION, POT_FRICTION = (5e-4, 5e-3, 1e-4), (5e-3, 5e-3, 1e-4)
STOVE_HALF = (0.095, 0.095, 0.02)
BURNER_HALF, BURNER_Z = (0.095, 0.095, 0.0005), 0.022
BURNER_SITE_RADIUS = 0.0625
BUTTON_BASE = (0.04, 0.02)  # radius, half height
HINGE_Z = 0.03
SWITCH_STEM_HALF, SWITCH_STEM_Z = (0.025, 0.007, 0.025), 0.05
SWITCH_PAD, SWITCH_PAD_Z = (0.0325, 0.0125), 0.08  # radius, half thickness (along the switch's y)
SWITCH_RANGE = (-0.3, 0.3)
SWITCH_OFF = -0.3  # hinge at every reset
SWITCH_DAMPING, SWITCH_FRICTIONLOSS = 0.1, 0.1
SWITCH_INERTIAL = {
    "pos": "0.0296816 -0.00152345 0",
    "quat": "0.701072 0 0 0.713091",
    "mass": "0.243455",
    "diaginertia": "0.0913751 0.0521615 0.043714",
}  # MimicGen's (the task zoo's)
SERVING_HALF, SERVING_Z = (0.07, 0.10, 0.001), 0.022
FIXTURE_Z = {"stove": 0.895, "button": 0.895, "serving_region": 0.878}  # MimicGen's hard-coded heights
SERVING_WITHIN = (0.05, 0.10, 0.05)  # pot origin to serving region origin, per axis


class Part(CompositeObject):
    """A CompositeObject of (name, type, size, position, quat, material) geoms about its origin, with
    MimicGen's footprint for the placement sampler (``radius``, ``bottom`` / ``top`` z offsets)."""

    def __init__(
        self,
        name: str,
        geoms: list,
        half: tuple,
        radius: float,
        bottom: float,
        top: float,
        joints="default",
        sites=None,
        density: float = 1000.0,
        frictions=None,
        obj_types="all",
    ):
        self._radius, self._bottom_z, self._top_z = radius, bottom, top
        super().__init__(
            **composite_kwargs(
                name,
                geoms,
                half,
                geom_frictions=frictions,
                density=density,
                joints=joints,
                sites=sites,
                obj_types=obj_types,
            )
        )
        add_materials(self, geoms)

    @property
    def bottom_offset(self) -> np.ndarray:
        return np.array([0.0, 0.0, self._bottom_z])

    @property
    def top_offset(self) -> np.ndarray:
        return np.array([0.0, 0.0, self._top_z])

    @property
    def horizontal_radius(self) -> float:
        return self._radius


def make_pot(name: str = "PotObject") -> Part:
    steel = textured("SteelScratched", "pot_steel")
    geoms = [(n, "box", s, p, IDENTITY, steel) for n, s, p in POT_BOXES]
    frictions = [POT_BOTTOM_FRICTION] + [POT_FRICTION] * (len(POT_BOXES) - 1)
    # MimicGen's footprint radius (the task zoo's length * sqrt 2), bottom at the plate's underside
    return Part(
        name,
        geoms,
        half=(0.057, 0.067, 0.0445),
        radius=0.015 * np.sqrt(2),
        bottom=POT_BOTTOM,
        top=0.087,
        density=POT_DENSITY,
        frictions=frictions,
    )


def make_stove(name: str = "Stove1") -> Part:
    metal, burner = textured("Metal", "stove_metal"), textured("SteelBrushed", "stove_burner")
    geoms = [
        ("base", "box", STOVE_HALF, (0.0, 0.0, 0.0), IDENTITY, metal),
        ("collision_burner", "box", BURNER_HALF, (0.0, 0.0, BURNER_Z), IDENTITY, burner),
    ]
    site = {
        "name": "burner_on",
        "type": "cylinder",
        "pos": f"0 0 {BURNER_Z + 0.0011}",
        "size": f"{BURNER_SITE_RADIUS} 0.0006",
        "rgba": "1 0 0 0",
    }
    return Part(name, geoms, half=(0.095, 0.095, 0.0225), radius=0.1, bottom=-0.02, top=0.02, joints=None, sites=[site])


def make_serving_region(name: str = "ServingRegionRed") -> Part:
    red = textured("WoodRed", "serving_region")
    geoms = [("plate", "box", SERVING_HALF, (0.0, 0.0, SERVING_Z), IDENTITY, red)]
    return Part(
        name, geoms, half=(0.07, 0.10, 0.023), radius=0.123, bottom=-0.3, top=0.3, joints=None, obj_types="visual"
    )


class ButtonObject(CompositeBodyObject):
    """The stove's switch: a fixed base and the switch (stem and pad) on a hinge (see the module docstring)."""

    def __init__(self, name: str = "Button1"):
        metal = textured("Metal", "button_metal")
        base = Part(
            "base",
            [("base", "cylinder", BUTTON_BASE, (0.0, 0.0, 0.0), IDENTITY, metal)],
            half=(0.04, 0.04, 0.02),
            radius=0.04,
            bottom=-0.02,
            top=0.02,
            joints=None,
        )
        switch = Part(
            "switch",
            [
                ("switch", "box", SWITCH_STEM_HALF, (0.0, 0.0, SWITCH_STEM_Z), IDENTITY, metal),
                ("switch_pad", "cylinder", SWITCH_PAD, (0.0, 0.0, SWITCH_PAD_Z), _ALONG_Y, metal),
            ],
            half=(0.0325, 0.0125, 0.0625),
            radius=0.0325,
            bottom=0.0,
            top=0.1125,
            joints=None,
        )
        hinge = {
            "name": "hinge",
            "type": "hinge",
            "axis": "1 0 0",
            "pos": f"0 0 {HINGE_Z}",
            "limited": "true",
            "range": f"{SWITCH_RANGE[0]} {SWITCH_RANGE[1]}",
            "damping": str(SWITCH_DAMPING),
            "frictionloss": str(SWITCH_FRICTIONLOSS),
        }
        super().__init__(
            name=name,
            objects=[base, switch],
            object_locations=[(0.0, 0.0, 0.0), (0.0, 0.0, 0.0)],
            object_parents=[None, base.root_body],
            joints=None,
            body_joints={switch.root_body: [hinge]},
        )
        body = find_elements(root=self._obj, tags="body", attribs={"name": self.switch_body}, return_first=True)
        body.insert(0, new_element("inertial", name=None, **SWITCH_INERTIAL))

    @property
    def switch_body(self) -> str:
        return self.naming_prefix + "switch_root"

    @property
    def hinge_joint(self) -> str:
        return self.naming_prefix + "hinge"

    @property
    def pad_geom(self) -> str:
        return self.naming_prefix + "switch_pad"

    # MimicGen's footprint (ButtonObjectNew); heights are unused (the fixture's z is hard-coded)
    @property
    def bottom_offset(self) -> np.ndarray:
        return np.array([0.0, 0.0, -0.02])

    @property
    def top_offset(self) -> np.ndarray:
        return np.array([0.0, 0.0, 0.1125])

    @property
    def horizontal_radius(self) -> float:
        return 0.04


class Kitchen_D1(TabletopTask):
    """Stove on, pot on the stove, bread into the pot, pot to the serving region, stove off
    (MimicGen's Kitchen D1; see the module docstring)."""

    TABLE_FULL_SIZE = (1.0, 0.8, 0.05)
    TABLE_OFFSET = (-0.2, 0.0, 0.9)
    TABLE_FRICTION = (0.6, 0.005, 0.0001)
    GRIPPER_TARGETS = ("bread", "pot")
    FIXTURES: ClassVar[tuple[str, ...]] = ("stove", "button", "serving_region")

    def make_objects(self) -> dict[str, MujocoObject]:
        material = CustomMaterial(
            texture="Bread",
            tex_name="bread",
            mat_name="bread_mat",
            tex_attrib={"type": "cube"},
            mat_attrib={"texrepeat": "3 3", "specular": "0.4", "shininess": "0.1"},
        )
        self.bread = BoxObject(
            name="cube_bread", size=list(BREAD_HALF), rgba=[1, 0, 0, 1], material=material, density=BREAD_DENSITY
        )
        self.pot = make_pot()
        self.stove = make_stove()
        self.button = ButtonObject()
        self.serving_region = make_serving_region()
        self._fixture_pose = {name: np.zeros(4) for name in self.FIXTURES}
        self._cooked = False
        return {
            "bread": self.bread,
            "pot": self.pot,
            "stove": self.stove,
            "button": self.button,
            "serving_region": self.serving_region,
        }

    def placements(self) -> dict[str, Placement]:
        # MimicGen's order and ranges; the fixtures' heights are replaced by FIXTURE_Z
        return {
            "bread": Placement(x=(-0.2, 0.0), y=(-0.25, -0.05), rotation=(-np.pi / 2, np.pi / 2), z_offset=0.01),
            "pot": Placement(x=(0.08, 0.18), y=(-0.2, -0.05), rotation=(-np.pi / 6, np.pi / 6), z_offset=0.0075),
            "stove": Placement(x=(0.06, 0.23), y=(0.095, 0.25), rotation=(0.0, 0.0), z_offset=0.02),
            "button": Placement(x=(-0.2, 0.06), y=(0.05, 0.2), rotation=(np.pi, np.pi), z_offset=0.02),
            "serving_region": Placement(x=(0.345, 0.345), y=(-0.2, -0.05), rotation=(0.0, 0.0), z_offset=0.003),
        }

    def place(self, obj: MujocoObject, pos: np.ndarray, quat: np.ndarray) -> None:
        """Free objects on their joints; the fixed bodies in the model, at MimicGen's heights."""
        for name in self.FIXTURES:
            if obj is self.objects[name]:
                self.set_fixture_pose(
                    name, np.array([pos[0], pos[1], FIXTURE_Z[name], 2 * np.arctan2(quat[3], quat[0])])
                )
                return
        super().place(obj, pos, quat)

    def _setup_references(self) -> None:
        super()._setup_references()
        model = self.sim.model
        self.pot_body_id = self.obj_body_id["pot"]
        self.bread_body_id = self.obj_body_id["bread"]
        self.serving_body_id = self.obj_body_id["serving_region"]
        self.switch_qpos_addr = model.get_joint_qpos_addr(self.button.hinge_joint)
        self.switch_dof = model.jnt_dofadr[model.joint_name2id(self.button.hinge_joint)]
        self.burner_site_id = model.site_name2id(self.stove.naming_prefix + "burner_on")
        self._fixture_pose = {name: yaw_pose(model, self.obj_body_id[name]) for name in self.FIXTURES}

    def extra_sensors(self) -> list:
        @sensor(modality="object")
        def button_joint_pos(obs_cache):
            return np.array([self.switch_angle])

        @sensor(modality="object")
        def stove_on(obs_cache):
            return np.array([float(self.stove_on())])

        return [button_joint_pos, stove_on]

    # ------------------------------------------------------------------ episode state
    def set_fixture_pose(self, name: str, pose: np.ndarray) -> None:
        pose = np.array(pose, dtype=np.float64)
        if pose.shape != (4,) or not np.all(np.isfinite(pose)):
            raise ConfigError(f"Kitchen_D1 {name}_pose: expected a finite (4,) [x, y, z, yaw], got shape {pose.shape}")
        self._fixture_pose[name] = pose
        set_yaw_pose(self.sim.model, self.obj_body_id[name], pose)
        self.sim.forward()

    def fixture_pose(self, name: str) -> np.ndarray:
        """(4,) [x, y, z, yaw] of a fixed body, as last set."""
        return self._fixture_pose[name].copy()

    @property
    def stove_cooked(self) -> bool:
        """Latched: the stove was on with the bread touching the pot and the pot on the burner."""
        return self._cooked

    def episode_task_state(self) -> dict[str, np.ndarray]:
        """Episode randomness and history outside the MuJoCo state (see ``SimEnv.task_state``)."""
        state = {f"{name}_pose": self.fixture_pose(name) for name in self.FIXTURES}
        state["stove_cooked"] = np.array(self._cooked)
        return state

    def set_episode_task_state(self, state: dict[str, np.ndarray]) -> None:
        keys = {f"{name}_pose" for name in self.FIXTURES} | {"stove_cooked"}
        if set(state) != keys:
            raise ConfigError(f"Kitchen_D1 task state needs exactly {sorted(keys)}, got keys {sorted(state)}")
        for name in self.FIXTURES:
            self.set_fixture_pose(name, state[f"{name}_pose"])
        self._cooked = bool(np.asarray(state["stove_cooked"]))

    def _reset_internal(self) -> None:
        """Stock placement (fixed bodies in the model), the switch off, nothing cooked yet."""
        super()._reset_internal()
        self.sim.data.qpos[self.switch_qpos_addr] = SWITCH_OFF
        self.sim.data.qvel[self.switch_dof] = 0.0
        self._cooked = False
        self.sim.forward()
        self._show_burner()

    def _post_action(self, action):
        self._update_cooked()
        self._show_burner()
        return super()._post_action(action)

    def _get_observations(self, force_update: bool = False):
        self._show_burner()  # also after a reset_to
        return super()._get_observations(force_update=force_update)

    def _show_burner(self) -> None:
        self.sim.model.site_rgba[self.burner_site_id][3] = 1.0 if self.stove_on() else 0.0

    def _update_cooked(self) -> None:
        if not self._cooked and self.stove_on() and self.bread_in_pot() and self.pot_on_stove():
            self._cooked = True

    # ------------------------------------------------------------------ task
    @property
    def switch_angle(self) -> float:
        """The switch's hinge (rad): -0.3 off at reset, on at or above 0, at most 0.3."""
        return float(self.sim.data.qpos[self.switch_qpos_addr])

    def stove_on(self) -> bool:
        return self.switch_angle >= 0.0

    def bread_in_pot(self) -> bool:
        return bool(self.check_contact(self.bread, self.pot))

    def pot_on_stove(self) -> bool:
        """MimicGen's test: the pot's bottom plate touches the burner plate."""
        return bool(
            self.check_contact(self.pot.naming_prefix + "body_0", self.stove.naming_prefix + "collision_burner")
        )

    def pot_in_serving_region(self) -> bool:
        offset = np.abs(
            np.array(self.sim.data.body_xpos[self.serving_body_id])
            - np.array(self.sim.data.body_xpos[self.pot_body_id])
        )
        return bool(np.all(offset < SERVING_WITHIN))

    def _check_success(self) -> bool:
        """The pot in the serving region, the stove off, the bread in the pot, and cooked on the way."""
        return self.pot_in_serving_region() and not self.stove_on() and self.bread_in_pot() and self._cooked
