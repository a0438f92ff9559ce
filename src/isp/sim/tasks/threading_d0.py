"""MimicGen's Threading D0, rebuilt asset-free on robosuite 1.5: thread a needle through a tripod's ring.

Objects (all primitive geoms, robosuite's wood textures; sizes are half-lengths, metres, in the
object frame, origin at the centre of the object's bounding box):

* needle (``needle_obj``, box 0.02 x 0.08 x 0.02 overall): a handle cube 0.02^3 at y = +0.06 and a
  thin bar 0.005 x 0.06 x 0.005 at y = -0.02 (its tip at y = -0.08), low friction (0.3).
* tripod (``tripod_obj``, box 0.05 x 0.05 x 0.1 overall): three capsule legs (radius 0.01, half
  length 0.03) leaning 30 degrees inward, a base plate 0.05 x 0.05 x 0.005, a post 0.005^2 x 0.043
  and on top a square ring in the object's y-z plane: a 6 x 6 grid of 0.004 m cells (boxes
  0.005 x 0.002 x 0.002) with the inner 4 x 4 left open, so the hole is 0.016 x 0.016 m, 0.01 m
  deep along the object's x axis, centred at (0, 0, 0.088).

Initial state of D0 (uniform, about the table centre (0, 0, 0.8)): the needle at x in [-0.2, -0.05],
y in [0.15, 0.25], yaw in [-2 pi/3, -pi/3] (its tip then points roughly at the robot); the tripod
fixed at (0, -0.15) with yaw pi/2 (the hole axis along world y). Both are free bodies, so the whole
episode state is in the MuJoCo state. Success: the bar's centre within 0.012 m (the ring's half
size) of the ring's centre.
"""

from __future__ import annotations

import numpy as np
from robosuite.models.objects import CompositeObject, MujocoObject

from isp.sim.tasks.tabletop import Placement, TabletopTask, textured

LOW_FRICTION = (0.3, 5e-3, 1e-4)  # needle bar and ring: slides through easily


def _axis_angle_quat(axis: np.ndarray, angle: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of a rotation by ``angle`` about ``axis``."""
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    return (float(np.cos(angle / 2)), *(float(v) for v in np.sin(angle / 2) * axis))


class _Geoms:
    """Accumulates CompositeObject geom arguments (locations relative to the object's centre)."""

    def __init__(self, material: str):
        self.material = material
        self.args: dict[str, list] = {
            key: []
            for key in (
                "geom_types",
                "geom_sizes",
                "geom_locations",
                "geom_quats",
                "geom_names",
                "geom_materials",
                "geom_frictions",
            )
        }

    def add(self, name: str, kind: str, size, pos, quat=(1.0, 0.0, 0.0, 0.0), friction=None) -> None:
        for key, value in zip(self.args, (kind, tuple(size), tuple(pos), tuple(quat), name, self.material, friction)):
            self.args[key].append(value)


class NeedleObject(CompositeObject):
    """A thin bar (the needle, along the object's -y) sticking out of a cubic handle (at +y)."""

    BAR_HALF = (0.005, 0.06, 0.005)
    BAR_POS = (0.0, -0.02, 0.0)
    HANDLE_HALF = (0.02, 0.02, 0.02)
    HANDLE_POS = (0.0, 0.06, 0.0)
    TOTAL_HALF = (0.02, 0.08, 0.02)

    def __init__(self, name: str):
        self._name = name
        geoms = _Geoms("darkwood_mat")
        geoms.add("needle", "box", self.BAR_HALF, self.BAR_POS, friction=LOW_FRICTION)
        geoms.add("handle", "box", self.HANDLE_HALF, self.HANDLE_POS)
        super().__init__(
            name=name,
            total_size=self.TOTAL_HALF,
            density=100.0,
            locations_relative_to_center=True,
            obj_types="all",
            **geoms.args,
        )
        self.append_material(textured("WoodDark", "darkwood"))


class RingTripodObject(CompositeObject):
    """A three-legged stand carrying a square ring whose hole runs along the object's x axis."""

    TOTAL_HALF = (0.05, 0.05, 0.1)
    CELL_HALF = (0.005, 0.002, 0.002)  # ring cells: 0.01 deep along x, 0.004 x 0.004 in the y-z plane
    GRID = 6  # cells per side; the inner (GRID - 2)^2 are open
    RING_CENTER = np.array((0.0, 0.0, 0.088))
    LEG_RADIUS, LEG_HALF_LENGTH, LEG_TILT = 0.01, 0.03, np.pi / 6
    LEG_XY = ((-0.04, -0.04), (-0.04, 0.04), (0.04, 0.0))
    LEG_Z = -0.06

    def __init__(self, name: str):
        self._name = name
        geoms = _Geoms("lightwood_mat")
        self.ring_half_size = np.array(
            [self.CELL_HALF[0], self.GRID * self.CELL_HALF[1], self.GRID * self.CELL_HALF[2]]
        )
        self.num_ring_geoms = 0
        for k in range(self.GRID):  # rows along z
            for j in range(self.GRID):  # columns along y
                if 0 < k < self.GRID - 1 and 0 < j < self.GRID - 1:
                    continue
                offset = (np.array([j, k]) - (self.GRID - 1) / 2) * 2 * self.CELL_HALF[1]
                pos = self.RING_CENTER + [0.0, offset[0], offset[1]]
                geoms.add(f"ring_{self.num_ring_geoms}", "box", self.CELL_HALF, pos, friction=LOW_FRICTION)
                self.num_ring_geoms += 1
        for i, (x, y) in enumerate(self.LEG_XY):
            # lean each leg's top towards the centre: rotate about (centre direction) x z
            inward = -np.array([x, y, 0.0]) / np.hypot(x, y)
            quat = _axis_angle_quat(np.cross(inward, [0.0, 0.0, 1.0]), -self.LEG_TILT)
            geoms.add(f"tripod_{i}", "capsule", (self.LEG_RADIUS, self.LEG_HALF_LENGTH), (x, y, self.LEG_Z), quat)
        geoms.add("post_0", "box", (0.05, 0.05, 0.005), (0.0, 0.0, -0.015))  # base plate
        geoms.add("post_1", "box", (0.005, 0.005, 0.043), (0.0, 0.0, 0.033))  # post up to the ring
        super().__init__(
            name=name,
            total_size=self.TOTAL_HALF,
            density=100.0,
            solref=(0.02, 1.0),
            solimp=(0.9, 0.95, 0.001),
            locations_relative_to_center=True,
            obj_types="all",
            **geoms.args,
        )
        self.append_material(textured("WoodLight", "lightwood"))


class Threading_D0(TabletopTask):
    """Pick up the needle and push its bar through the tripod's ring (MimicGen Threading, D0).

    Sparse reward: ``reward_scale`` on success, else 0."""

    GRIPPER_TARGETS = ("needle", "tripod")

    def make_objects(self) -> dict[str, MujocoObject]:
        self.needle = NeedleObject("needle_obj")
        self.tripod = RingTripodObject("tripod_obj")
        return {"needle": self.needle, "tripod": self.tripod}

    def placements(self) -> dict[str, Placement]:
        return {
            "needle": Placement(x=(-0.2, -0.05), y=(0.15, 0.25), rotation=(-2 * np.pi / 3, -np.pi / 3)),
            "tripod": Placement(x=(0.0, 0.0), y=(-0.15, -0.15), rotation=(np.pi / 2, np.pi / 2), z_offset=0.001),
        }

    def _setup_references(self) -> None:
        super()._setup_references()
        model = self.sim.model
        self.needle_geom_id = model.geom_name2id(f"{self.needle.naming_prefix}needle")
        self.ring_geom_ids = np.array(
            [model.geom_name2id(f"{self.tripod.naming_prefix}ring_{i}") for i in range(self.tripod.num_ring_geoms)]
        )

    def ring_center(self) -> np.ndarray:
        """(3,) world centre of the ring: the mean of its cell geoms' centres."""
        return np.array(self.sim.data.geom_xpos[self.ring_geom_ids]).mean(0)

    def needle_center(self) -> np.ndarray:
        """(3,) world centre of the needle's bar."""
        return np.array(self.sim.data.geom_xpos[self.needle_geom_id])

    def _check_success(self) -> bool:
        """The bar's centre within the ring's half size (0.012 m) of the ring's centre."""
        return bool(np.linalg.norm(self.needle_center() - self.ring_center()) < self.tripod.ring_half_size[1])

    def visualize(self, vis_settings) -> None:
        super().visualize(vis_settings=vis_settings)
        if vis_settings["grippers"]:
            self._visualize_gripper_to_target(gripper=self.robots[0].gripper, target=self.needle)
