"""MimicGen's drawer cabinet rebuilt from boxes, and the base of the tasks that use it (HammerCleanup,
MugCleanup): a fixed cabinet whose randomised pose is episode task state.

``CabinetObject`` (robosuite's wood textures: red wood, a light wood handle; sizes are half-lengths in
metres): a fixed housing (overall 0.236 x 0.224 x 0.13 m; two side walls, back wall, floor, roof,
two front posts) open towards the cabinet's -y, and a drawer on a slide joint along the cabinet's y
axis (range [-1, 0] m, 0 = closed, negative = pulled out, damping 100, 7.85 kg as in MimicGen): a
front panel, back and side walls 0.028 high, the bottom plate ``CabinetObject_drawer_bottom``
(0.08 x 0.09 x 0.008) and a handle bar along the cabinet's x axis (two cylinder stand-offs and a
cylinder bar of radius 0.009) 0.16 m in front of the drawer's centre (site
``CabinetObject_drawer_handle``). As in MimicGen's model, the drawer touches the housing nowhere
until, about 0.145 m out, its back wall catches on the front posts (a stop; a hard pull, some 100 N,
can wedge it there).

``LongCabinetObject`` (CoffeePreparation's, MimicGen's ``LongDrawerObject``): the same cabinet
lengthened by 0.063 m towards its front (side walls, floor and roof longer, the front posts 0.063
further out), with a longer drawer: the bottom plate 0.08 x 0.12 x 0.008 reaching 0.06 further
forward, low side rails (0.008 x 0.114 x 0.008) instead of walls, and the front panel and handle
0.06 further out. Its drawer stops about 0.198 m out.

``CabinetTask``: a :class:`isp.sim.tasks.tabletop.TabletopTask` with the cabinet under the name ``cabinet``.
The cabinet is a fixed body, so its pose is part of the model, not of the MuJoCo state: it is drawn
from ``env.rng`` at every reset (its base at the task's ``CABINET_Z``) and exposed through
:meth:`CabinetTask.episode_task_state`; sensors ``drawer_handle_pos`` and ``drawer_joint_pos``.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from robosuite.models.objects import CompositeBodyObject, MujocoObject
from robosuite.utils.mjcf_utils import find_elements, new_element
from robosuite.utils.observables import sensor

from isp.errors import ConfigError
from isp.sim.tasks.tabletop import TabletopTask, composite, set_yaw_pose, textured, yaw_pose

# (name, half size, position) of the housing's boxes, in the cabinet frame
HOUSING_BOXES = (
    ("left", (0.008, 0.112, 0.064), (-0.11, 0.0, 0.065)),
    ("right", (0.008, 0.112, 0.064), (0.11, 0.0, 0.065)),
    ("back", (0.102, 0.008, 0.064), (0.0, 0.092, 0.062)),
    ("floor", (0.102, 0.102, 0.014), (0.0, -0.008, 0.004)),
    ("roof", (0.102, 0.102, 0.008), (0.0, 0.01, 0.121)),
    ("post_left", (0.012, 0.012, 0.064), (-0.102, -0.1, 0.065)),
    ("post_right", (0.012, 0.012, 0.064), (0.102, -0.1, 0.065)),
)
# the drawer's boxes, in the drawer frame (its origin at DRAWER_POS in the cabinet frame)
DRAWER_BOXES = (
    ("front", (0.088, 0.010, 0.046), (0.0, -0.095, 0.007)),
    ("back", (0.095, 0.008, 0.028), (0.0, 0.065, 0.008)),
    ("left", (0.008, 0.084, 0.028), (-0.072, 0.0, 0.0)),
    ("right", (0.008, 0.084, 0.028), (0.072, 0.0, 0.0)),
    ("bottom", (0.08, 0.09, 0.008), (0.0, 0.0, -0.04)),
)
DRAWER_POS = (0.0, -0.01, 0.076)
HANDLE_RADIUS = 0.009
HANDLE_POS = (0.0, -0.16, 0.04)  # centre of the handle bar in the drawer frame
HANDLE_HALF_LENGTH = 0.05 + HANDLE_RADIUS  # the bar spans the stand-offs' outer faces
STANDOFF_HALF_LENGTH = 0.03
STANDOFF_X = 0.05
DRAWER_MASS = 7.85398  # MimicGen's drawer inertial (its geometry is nearly massless)
DRAWER_DAMPING = 100.0
DRAWER_RANGE = (-1.0, 0.0)
CLOSED_ABOVE = -0.01  # slide joint position (m) above which the drawer counts as closed

_ALONG_Y = (np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0)  # (w, x, y, z): cylinder axis z -> y
_ALONG_X = (np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0)  # cylinder axis z -> x


class CabinetObject(CompositeBodyObject):
    """A fixed box housing with a drawer on a slide joint (see the module docstring)."""

    HOUSING_BOXES: ClassVar[tuple] = HOUSING_BOXES
    HOUSING_HALF: ClassVar[tuple[float, float, float]] = (0.118, 0.112, 0.065)
    DRAWER_BOXES: ClassVar[tuple] = DRAWER_BOXES
    DRAWER_HALF: ClassVar[tuple[float, float, float]] = (0.095, 0.17, 0.053)
    HANDLE_POS: ClassVar[tuple[float, float, float]] = HANDLE_POS

    def __init__(self, name: str = "CabinetObject"):
        identity = (1.0, 0.0, 0.0, 0.0)
        red, light = textured("WoodRed", "cabinet_wood"), textured("WoodLight", "handle_wood")
        housing = composite(
            "housing", [(n, "box", s, p, identity, red) for n, s, p in self.HOUSING_BOXES], half=self.HOUSING_HALF
        )
        bar = self.HANDLE_POS
        standoff_y = bar[1] + STANDOFF_HALF_LENGTH  # the stand-offs run from the bar back to the front panel
        handle = [
            (
                "handle_left",
                "cylinder",
                (HANDLE_RADIUS, STANDOFF_HALF_LENGTH),
                (-STANDOFF_X, standoff_y, bar[2]),
                _ALONG_Y,
                light,
            ),
            (
                "handle_right",
                "cylinder",
                (HANDLE_RADIUS, STANDOFF_HALF_LENGTH),
                (STANDOFF_X, standoff_y, bar[2]),
                _ALONG_Y,
                light,
            ),
            ("handle_bar", "cylinder", (HANDLE_RADIUS, HANDLE_HALF_LENGTH), bar, _ALONG_X, light),
        ]
        drawer = composite(
            "drawer",
            [(n, "box", s, p, identity, red) for n, s, p in self.DRAWER_BOXES] + handle,
            half=self.DRAWER_HALF,
            sites=[{"name": "handle", "pos": " ".join(str(v) for v in bar), "size": "0.005", "rgba": "0 0 0 0"}],
        )
        slide = {
            "name": "slide",
            "type": "slide",
            "axis": "0 1 0",
            "limited": "true",
            "range": f"{DRAWER_RANGE[0]} {DRAWER_RANGE[1]}",
            "damping": str(DRAWER_DAMPING),
        }
        super().__init__(
            name=name,
            objects=[housing, drawer],
            object_locations=[(0.0, 0.0, 0.0), DRAWER_POS],
            object_parents=[None, housing.root_body],
            joints=None,
            body_joints={drawer.root_body: [slide]},
        )
        body = find_elements(root=self._obj, tags="body", attribs={"name": self.drawer_body}, return_first=True)
        body.insert(
            0, new_element("inertial", name=None, pos="0 0 0", mass=str(DRAWER_MASS), diaginertia="0.05 0.05 0.05")
        )

    @property
    def drawer_body(self) -> str:
        return self.naming_prefix + "drawer_root"

    @property
    def housing_body(self) -> str:
        return self.naming_prefix + "housing_root"

    @property
    def bottom_geom(self) -> str:
        return self.naming_prefix + "drawer_bottom"

    @property
    def handle_site(self) -> str:
        return self.naming_prefix + "drawer_handle"

    # the placement sampler's footprint of the cabinet (MimicGen's values)
    @property
    def bottom_offset(self) -> np.ndarray:
        return np.array([0.0, 0.0, -0.065])

    @property
    def top_offset(self) -> np.ndarray:
        return np.array([0.0, 0.0, 0.065])

    @property
    def horizontal_radius(self) -> float:
        return 0.15


# MimicGen's long drawer cabinet (drawer_long.xml): housing and drawer boxes, cabinet / drawer frames
LONG_HOUSING_BOXES = (
    ("left", (0.008, 0.1435, 0.064), (-0.11, -0.0315, 0.065)),
    ("right", (0.008, 0.1435, 0.064), (0.11, -0.0315, 0.065)),
    ("back", (0.102, 0.008, 0.064), (0.0, 0.092, 0.062)),
    ("floor", (0.102, 0.1335, 0.014), (0.0, -0.0395, 0.004)),
    ("roof", (0.102, 0.1335, 0.008), (0.0, -0.0215, 0.121)),
    ("post_left", (0.012, 0.012, 0.064), (-0.102, -0.163, 0.065)),
    ("post_right", (0.012, 0.012, 0.064), (0.102, -0.163, 0.065)),
)
LONG_DRAWER_BOXES = (
    ("front", (0.088, 0.010, 0.046), (0.0, -0.155, 0.007)),
    ("back", (0.095, 0.008, 0.028), (0.0, 0.065, 0.008)),
    ("left", (0.008, 0.114, 0.008), (-0.072, -0.042, -0.015)),
    ("right", (0.008, 0.114, 0.008), (0.072, -0.042, -0.015)),
    ("bottom", (0.08, 0.12, 0.008), (0.0, -0.04, -0.03)),
)
LONG_HANDLE_POS = (0.0, -0.22, 0.04)


class LongCabinetObject(CabinetObject):
    """MimicGen's ``LongDrawerObject`` from boxes: the cabinet and drawer lengthened towards the front
    (see the module docstring)."""

    HOUSING_BOXES = LONG_HOUSING_BOXES
    HOUSING_HALF = (0.118, 0.1435, 0.065)
    DRAWER_BOXES = LONG_DRAWER_BOXES
    DRAWER_HALF = (0.095, 0.23, 0.053)
    HANDLE_POS = LONG_HANDLE_POS


class CabinetTask(TabletopTask):
    """A tabletop task with ``self.cabinet`` (a :class:`CabinetObject` named ``cabinet`` in
    :meth:`make_objects`) placed as a fixed body; see the module docstring."""

    CABINET_Z: ClassVar[float]  # height of the cabinet's base (MimicGen fixes it)

    def place(self, obj: MujocoObject, pos: np.ndarray, quat: np.ndarray) -> None:
        """Free objects on their joints; the cabinet (a fixed body) in the model, its base at CABINET_Z."""
        if obj is self.cabinet:
            self.set_cabinet_pose(np.array([pos[0], pos[1], self.CABINET_Z, 2 * np.arctan2(quat[3], quat[0])]))
        else:
            super().place(obj, pos, quat)

    def _setup_references(self) -> None:
        super()._setup_references()
        model = self.sim.model
        self.cabinet_body_id = self.obj_body_id["cabinet"]
        self.drawer_body_id = model.body_name2id(self.cabinet.drawer_body)
        self.drawer_qpos_addr = model.get_joint_qpos_addr(self.cabinet.joints[0])
        self.handle_site_id = model.site_name2id(self.cabinet.handle_site)
        self._cabinet_pose = yaw_pose(model, self.cabinet_body_id)

    def extra_sensors(self) -> list:
        data = self.sim.data

        @sensor(modality="object")
        def drawer_handle_pos(obs_cache):
            return np.array(data.site_xpos[self.handle_site_id])

        @sensor(modality="object")
        def drawer_joint_pos(obs_cache):
            return np.array([self.drawer_qpos])

        return [drawer_handle_pos, drawer_joint_pos]

    # ------------------------------------------------------------------ episode state
    @property
    def drawer_qpos(self) -> float:
        """The drawer's slide joint (m): 0 closed, negative pulled out."""
        return float(self.sim.data.qpos[self.drawer_qpos_addr])

    @property
    def cabinet_pose(self) -> np.ndarray:
        """(4,) [x, y, z, yaw] of the cabinet in the world, as last set (the model holds it as a quaternion)."""
        return self._cabinet_pose.copy()

    def set_cabinet_pose(self, pose: np.ndarray) -> None:
        pose = np.array(pose, dtype=np.float64)
        if pose.shape != (4,) or not np.all(np.isfinite(pose)):
            raise ConfigError(
                f"{type(self).__name__} cabinet_pose: expected a finite (4,) [x, y, z, yaw], got shape {pose.shape}"
            )
        self._cabinet_pose = pose
        set_yaw_pose(self.sim.model, self.cabinet_body_id, pose)
        self.sim.forward()

    def episode_task_state(self) -> dict[str, np.ndarray]:
        """Episode randomness outside the MuJoCo state (see ``SimEnv.task_state``)."""
        return {"cabinet_pose": self.cabinet_pose}

    def set_episode_task_state(self, state: dict[str, np.ndarray]) -> None:
        if set(state) != {"cabinet_pose"}:
            raise ConfigError(
                f"{type(self).__name__} task state needs exactly 'cabinet_pose', got keys {sorted(state)}"
            )
        self.set_cabinet_pose(state["cabinet_pose"])

    def drawer_closed(self) -> bool:
        return self.drawer_qpos > CLOSED_ABOVE


__all__ = ["CLOSED_ABOVE", "CabinetObject", "CabinetTask", "LongCabinetObject"]
