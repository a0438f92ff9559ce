"""The base of the tasks rebuilt here from primitive geoms: one Panda at a table, a few objects.

A subclass names its objects (:meth:`TabletopTask.make_objects`, ``{name: MujocoObject}``), where
each one starts (:meth:`TabletopTask.placements`: uniform x, y and rotation ranges about the table
top, drawn from ``env.rng``), what success is (``_check_success``) and, optionally, extra sensors.
The base builds the table arena with the robot at its edge, one placement sampler per object,
``<name>_pos`` / ``<name>_quat`` (xyzw) sensors of every object and ``gripper_to_<name>_pos`` of the
``GRIPPER_TARGETS``, places free objects on their joints at every reset, and gives the sparse reward
``reward_scale * success``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import TableArena
from robosuite.models.objects import CompositeObject, MujocoObject
from robosuite.models.tasks import ManipulationTask
from robosuite.utils.mjcf_utils import CustomMaterial
from robosuite.utils.observables import Observable, sensor
from robosuite.utils.placement_samplers import (
    SequentialCompositeSampler,
    UniformRandomSampler,
)
from robosuite.utils.transform_utils import convert_quat

from isp.errors import ConfigError


@dataclass(frozen=True)
class Placement:
    """Uniform initial pose of one object about the table top: x, y ranges (m), rotation range (rad)
    about ``axis`` of the object's initial frame, lifted ``z_offset`` above the table."""

    x: tuple[float, float]
    y: tuple[float, float]
    rotation: tuple[float, float]
    z_offset: float = 0.0
    axis: str = "z"


def textured(texture: str, name: str) -> CustomMaterial:
    """One of robosuite's textures (e.g. ``WoodRed``, ``Ceramic``) as a material named ``<name>_mat``."""
    return CustomMaterial(
        texture=texture,
        tex_name=name,
        mat_name=f"{name}_mat",
        tex_attrib={"type": "cube"},
        mat_attrib={"texrepeat": "1 1", "specular": "0.4", "shininess": "0.1"},
    )


Geom = tuple[str, str, tuple, tuple, tuple, CustomMaterial]


def composite_kwargs(name: str, geoms: list[Geom], half: tuple, **extra) -> dict:
    """``CompositeObject`` keyword arguments for (name, type, size, position, quat (wxyz), material)
    geoms, positions about its centre, ``half`` its bounding box's half size; ``extra`` (density,
    joints, sites, ...) passed on. Add the materials afterwards with :func:`add_materials`."""
    return dict(
        name=name,
        total_size=half,
        geom_types=[g[1] for g in geoms],
        geom_sizes=[g[2] for g in geoms],
        geom_locations=[g[3] for g in geoms],
        geom_quats=[g[4] for g in geoms],
        geom_names=[g[0] for g in geoms],
        geom_materials=[g[5].mat_attrib["name"] for g in geoms],
        locations_relative_to_center=True,
        **extra,
    )


def add_materials(obj: CompositeObject, geoms: list[Geom]) -> None:
    """Append each distinct material of ``geoms`` to ``obj`` once."""
    for material in {g[5].mat_attrib["name"]: g[5] for g in geoms}.values():
        obj.append_material(material)


def composite(
    name: str, geoms: list[Geom], half: tuple, sites: list[dict] | None = None, density: float = 100.0
) -> CompositeObject:
    """A jointless CompositeObject of (name, type, size, position, quat (wxyz), material) geoms,
    positions about its centre, ``half`` its bounding box's half size."""
    obj = CompositeObject(**composite_kwargs(name, geoms, half, density=density, joints=None, sites=sites))
    add_materials(obj, geoms)
    return obj


def yaw_pose(model, body: int) -> np.ndarray:
    """(4,) [x, y, z, yaw] of a fixed body rotated about z only, from the model."""
    quat = model.body_quat[body]  # wxyz
    return np.array([*model.body_pos[body], 2 * np.arctan2(quat[3], quat[0])])


def set_yaw_pose(model, body: int, pose: np.ndarray) -> None:
    """Move a fixed body to (4,) [x, y, z, yaw] in the model (not part of the MuJoCo state)."""
    model.body_pos[body] = pose[:3]
    model.body_quat[body] = [np.cos(pose[3] / 2), 0.0, 0.0, np.sin(pose[3] / 2)]


class TabletopTask(ManipulationEnv):
    """A Panda at a table with the objects of :meth:`make_objects`; see the module docstring."""

    TABLE_FULL_SIZE: ClassVar[tuple[float, float, float]] = (0.8, 0.8, 0.05)
    TABLE_OFFSET: ClassVar[tuple[float, float, float]] = (0.0, 0.0, 0.8)
    TABLE_FRICTION: ClassVar[tuple[float, float, float]] = (1.0, 5e-3, 1e-4)
    GRIPPER_TARGETS: ClassVar[tuple[str, ...]] = ()

    def __init__(
        self,
        robots,
        use_object_obs: bool = True,
        reward_scale: float | None = 1.0,
        reward_shaping: bool = False,
        initialization_noise="default",
        **kwargs: Any,
    ):
        name = type(self).__name__
        if "placement_initializer" in kwargs:
            raise ConfigError(f"{name} defines its own placement initializer")
        if reward_shaping:
            raise ConfigError(f"{name} has only the sparse reward (reward_shaping=False)")
        self.table_full_size = self.TABLE_FULL_SIZE
        self.table_friction = self.TABLE_FRICTION
        self.table_offset = np.array(self.TABLE_OFFSET)
        self.use_object_obs = use_object_obs
        self.reward_scale = reward_scale
        self.reward_shaping = False
        self.placement_initializer = None
        self.objects: dict[str, MujocoObject] = {}
        super().__init__(robots=robots, initialization_noise=initialization_noise, **kwargs)

    # ------------------------------------------------------------------ what a task defines
    def make_objects(self) -> dict[str, MujocoObject]:
        """The task's objects by sensor name (called once per model build, may draw from ``self.rng``)."""
        raise NotImplementedError

    def placements(self) -> dict[str, Placement]:
        """Initial-pose ranges of the objects that are placed at every reset."""
        raise NotImplementedError

    def extra_sensors(self) -> list:
        """More ``@sensor(modality="object")`` functions (e.g. a joint's position)."""
        return []

    def place(self, obj: MujocoObject, pos: np.ndarray, quat: np.ndarray) -> None:
        """Put a sampled object at ``pos`` / ``quat`` (wxyz); free objects go on their joint."""
        self.sim.data.set_joint_qpos(obj.joints[0], np.concatenate([np.asarray(pos), np.asarray(quat)]))

    # ------------------------------------------------------------------ model
    def _load_model(self) -> None:
        super()._load_model()
        robot = self.robots[0].robot_model
        robot.set_base_xpos(robot.base_xpos_offset["table"](self.table_full_size[0]))
        arena = TableArena(
            table_full_size=self.table_full_size, table_friction=self.table_friction, table_offset=self.table_offset
        )
        arena.set_origin([0, 0, 0])
        self.objects = self.make_objects()
        self.placement_initializer = SequentialCompositeSampler(name="ObjectSampler")
        for name, where in self.placements().items():
            self.placement_initializer.append_sampler(
                UniformRandomSampler(
                    name=f"{name}_sampler",
                    mujoco_objects=self.objects[name],
                    x_range=where.x,
                    y_range=where.y,
                    rotation=where.rotation,
                    rotation_axis=where.axis,
                    ensure_object_boundary_in_range=False,
                    ensure_valid_placement=True,
                    reference_pos=self.table_offset,
                    z_offset=where.z_offset,
                    rng=self.rng,
                )
            )
        self.model = ManipulationTask(
            mujoco_arena=arena,
            mujoco_robots=[r.robot_model for r in self.robots],
            mujoco_objects=list(self.objects.values()),
        )

    def _setup_references(self) -> None:
        super()._setup_references()
        self.obj_body_id = {name: self.sim.model.body_name2id(obj.root_body) for name, obj in self.objects.items()}

    def _setup_observables(self):
        observables = super()._setup_observables()
        if not self.use_object_obs:
            return observables
        sensors = [s for name in self.objects for s in self._pose_sensors(name)] + self.extra_sensors()
        arm_prefixes = self._get_arm_prefixes(self.robots[0], include_robot_name=False)
        full_prefixes = self._get_arm_prefixes(self.robots[0])
        sensors += [
            self._get_obj_eef_sensor(full, f"{name}_pos", f"{arm}gripper_to_{name}_pos", "object")
            for arm, full in zip(arm_prefixes, full_prefixes)
            for name in self.GRIPPER_TARGETS
        ]
        for s in sensors:
            observables[s.__name__] = Observable(name=s.__name__, sensor=s, sampling_rate=self.control_freq)
        return observables

    def _pose_sensors(self, name: str) -> list:
        """``<name>_pos`` (3,) and ``<name>_quat`` (4,) xyzw of an object's body in the world."""
        body = self.obj_body_id[name]

        @sensor(modality="object")
        def pos(obs_cache):
            return np.array(self.sim.data.body_xpos[body])

        @sensor(modality="object")
        def quat(obs_cache):
            return convert_quat(np.array(self.sim.data.body_xquat[body]), to="xyzw")

        pos.__name__, quat.__name__ = f"{name}_pos", f"{name}_quat"
        return [pos, quat]

    # ------------------------------------------------------------------ episodes
    def _reset_internal(self) -> None:
        super()._reset_internal()
        if self.deterministic_reset:
            return
        for pos, quat, obj in self.placement_initializer.sample().values():
            self.place(obj, pos, quat)
        self.sim.forward()

    def position(self, name: str) -> np.ndarray:
        """(3,) world position of an object's body."""
        return np.array(self.sim.data.body_xpos[self.obj_body_id[name]])

    def grasped(self, obj: MujocoObject) -> bool:
        return bool(self._check_grasp(gripper=self.robots[0].gripper, object_geoms=obj.contact_geoms))

    def reward(self, action=None) -> float:
        """Sparse: ``reward_scale`` (1 if None) on success, else 0."""
        return float(self._check_success()) * (1.0 if self.reward_scale is None else self.reward_scale)


__all__ = ["Placement", "TabletopTask", "composite", "set_yaw_pose", "textured", "yaw_pose"]
