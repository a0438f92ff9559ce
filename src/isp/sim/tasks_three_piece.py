"""MimicGen's ThreePieceAssembly D0 rebuilt on stock robosuite 1.5 from primitive boxes only.

Three rigid pieces, all in robosuite's red-wood texture (MimicGen's sizes, built from voxels of edge
``2 * unit``; listed as merged boxes, which is the same solid):

* ``base`` (unit 0.019 m): a 5 x 5 x 1 voxel plate (0.19 x 0.19 x 0.038 m) with a centred square
  through-hole of 3 x 3 voxels (0.114 m); heavy (density 10000), fixed at the table centre, yaw 0.
* ``piece_1`` (unit 0.017 m): a 3 x 3 x 1 voxel plate (0.102 m square, 0.034 m thick) that fits the
  hole with 6 mm play per side, with a 1 x 3 x 2 voxel ridge (0.034 wide, 0.068 tall) along its
  local y axis on top.
* ``piece_2`` (unit 0.02 m): an inverted U (0.12 m square, 0.16 m tall): two 1 x 3 x 2 voxel legs
  either side of a 0.04 m slot along local y (the ridge fits it with 3 mm play per side), a
  3 x 3 x 1 voxel roof and a 1-voxel (0.04 m) handle cube on top.

D0 initial states: the base at the table centre; each piece uniform in +-0.22 m about the table
centre with yaw pi/2 (so ridge and slot run along world x), placed without bounding-circle overlap.
Success (MimicGen): piece 1 within 2 cm of the base in x-y and not grasped, and piece 2 within
2 cm of piece 1 in x-y, its centre within 2 cm of ``base_z + 4 * 0.02`` in height, not grasped.

All three pieces are free bodies, so an episode is fully described by the MuJoCo state.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import TableArena
from robosuite.models.objects import CompositeObject
from robosuite.models.tasks import ManipulationTask
from robosuite.utils.mjcf_utils import CustomMaterial
from robosuite.utils.observables import Observable, sensor
from robosuite.utils.placement_samplers import (
    SequentialCompositeSampler,
    UniformRandomSampler,
)
from robosuite.utils.transform_utils import convert_quat

# (lower voxel corner, upper voxel corner), integer voxel indices (x, y, z) in the piece's bounding box
Block = tuple[tuple[int, int, int], tuple[int, int, int]]

BASE_UNIT, PIECE_1_UNIT, PIECE_2_UNIT = 0.019, 0.017, 0.02
BASE_VOXELS = (5, 5, 1)
BASE_BLOCKS: tuple[Block, ...] = (  # the ring around the 3 x 3 hole at voxels 1..3
    ((0, 0, 0), (5, 1, 1)),
    ((0, 4, 0), (5, 5, 1)),
    ((0, 1, 0), (1, 4, 1)),
    ((4, 1, 0), (5, 4, 1)),
)
PIECE_1_VOXELS = (3, 3, 3)
PIECE_1_BLOCKS: tuple[Block, ...] = (
    ((0, 0, 0), (3, 3, 1)),  # plate
    ((1, 0, 1), (2, 3, 3)),  # ridge along local y
)
PIECE_2_VOXELS = (3, 3, 4)
PIECE_2_BLOCKS: tuple[Block, ...] = (
    ((0, 0, 0), (1, 3, 2)),  # leg
    ((2, 0, 0), (3, 3, 2)),  # leg (the slot between them runs along local y)
    ((0, 0, 2), (3, 3, 3)),  # roof
    ((1, 1, 3), (2, 2, 4)),  # handle
)
DENSITIES = {"base": 10000.0, "piece_1": 100.0, "piece_2": 100.0}


def block_object(
    name: str, unit: float, voxels: Sequence[int], blocks: Sequence[Block], material: CustomMaterial, density: float
) -> CompositeObject:
    """A free rigid body made of boxes on a voxel grid of edge ``2 * unit``; the body origin is the centre
    of the ``voxels`` (nx, ny, nz) bounding box, ``total_size = unit * voxels`` (half extents)."""
    locations, sizes, names = [], [], []
    for i, (lo, hi) in enumerate(blocks):
        lo_a, hi_a = np.asarray(lo), np.asarray(hi)
        if np.any(hi_a <= lo_a) or np.any(lo_a < 0) or np.any(hi_a > np.asarray(voxels)):
            raise ValueError(f"{name}: block {i} {lo}..{hi} is empty or outside the {tuple(voxels)} voxel grid")
        locations.append(tuple(2.0 * unit * lo_a))  # corner of the block, from the bounding box's corner
        sizes.append(tuple(unit * (hi_a - lo_a)))  # half extents
        names.append(f"block{i}")
    obj = CompositeObject(
        name=name,
        total_size=[unit * n for n in voxels],
        geom_types=["box"] * len(blocks),
        geom_sizes=sizes,
        geom_locations=locations,
        geom_names=names,
        geom_materials=[material.name] * len(blocks),
        density=density,
        locations_relative_to_center=False,
        obj_types="all",
    )
    obj.append_material(material)
    return obj


class ThreePieceAssembly_D0(ManipulationEnv):
    """Insert piece 1 into the base's hole, then put piece 2 over piece 1's ridge (MimicGen D0)."""

    PIECE_RANGE = 0.22  # m, half-width of the square each piece is drawn from
    PIECE_YAW = 1.5708  # rad, MimicGen's fixed z-rotation of both pieces
    XY_THRESHOLD = 0.02
    Z_THRESHOLD = 0.02

    def __init__(
        self,
        robots,
        env_configuration="default",
        controller_configs=None,
        gripper_types="default",
        base_types="default",
        initialization_noise="default",
        table_full_size=(0.8, 0.8, 0.05),
        table_friction=(1.0, 5e-3, 1e-4),
        use_camera_obs=True,
        use_object_obs=True,
        reward_scale=1.0,
        reward_shaping=False,
        has_renderer=False,
        has_offscreen_renderer=True,
        render_camera="frontview",
        render_collision_mesh=False,
        render_visual_mesh=True,
        render_gpu_device_id=-1,
        control_freq=20,
        lite_physics=True,
        horizon=500,
        ignore_done=False,
        hard_reset=True,
        camera_names="agentview",
        camera_heights=256,
        camera_widths=256,
        camera_depths=False,
        camera_segmentations=None,
        renderer="mjviewer",
        renderer_config=None,
        seed=None,
    ):
        self.table_full_size = table_full_size
        self.table_friction = table_friction
        self.table_offset = np.array((0.0, 0.0, 0.8))
        self.reward_scale = reward_scale
        self.reward_shaping = reward_shaping  # sparse only: MimicGen defines no shaped reward for this task
        self.use_object_obs = use_object_obs
        self.placement_initializer = None
        super().__init__(
            robots=robots,
            env_configuration=env_configuration,
            controller_configs=controller_configs,
            base_types=base_types,
            gripper_types=gripper_types,
            initialization_noise=initialization_noise,
            use_camera_obs=use_camera_obs,
            has_renderer=has_renderer,
            has_offscreen_renderer=has_offscreen_renderer,
            render_camera=render_camera,
            render_collision_mesh=render_collision_mesh,
            render_visual_mesh=render_visual_mesh,
            render_gpu_device_id=render_gpu_device_id,
            control_freq=control_freq,
            lite_physics=lite_physics,
            horizon=horizon,
            ignore_done=ignore_done,
            hard_reset=hard_reset,
            camera_names=camera_names,
            camera_heights=camera_heights,
            camera_widths=camera_widths,
            camera_depths=camera_depths,
            camera_segmentations=camera_segmentations,
            renderer=renderer,
            renderer_config=renderer_config,
            seed=seed,
        )

    # ------------------------------------------------------------------ model
    def _load_model(self) -> None:
        super()._load_model()
        robot = self.robots[0].robot_model
        robot.set_base_xpos(robot.base_xpos_offset["table"](self.table_full_size[0]))
        arena = TableArena(table_full_size=self.table_full_size, table_friction=self.table_friction, table_offset=self.table_offset)
        arena.set_origin([0, 0, 0])

        wood = CustomMaterial(
            texture="WoodRed",
            tex_name="redwood",
            mat_name="redwood_mat",
            tex_attrib={"type": "cube"},
            mat_attrib={"texrepeat": "1 1", "specular": "0.4", "shininess": "0.1"},
        )
        self.base = block_object("base", BASE_UNIT, BASE_VOXELS, BASE_BLOCKS, wood, DENSITIES["base"])
        self.piece_1 = block_object("piece_1", PIECE_1_UNIT, PIECE_1_VOXELS, PIECE_1_BLOCKS, wood, DENSITIES["piece_1"])
        self.piece_2 = block_object("piece_2", PIECE_2_UNIT, PIECE_2_VOXELS, PIECE_2_BLOCKS, wood, DENSITIES["piece_2"])

        self.placement_initializer = SequentialCompositeSampler(name="ObjectSampler")
        ranges = {
            "base": ((0.0, 0.0), (0.0, 0.0)),
            "piece_1": ((-self.PIECE_RANGE, self.PIECE_RANGE), (self.PIECE_YAW, self.PIECE_YAW)),
            "piece_2": ((-self.PIECE_RANGE, self.PIECE_RANGE), (self.PIECE_YAW, self.PIECE_YAW)),
        }
        for obj in (self.base, self.piece_1, self.piece_2):
            xy_range, rotation = ranges[obj.name]
            self.placement_initializer.append_sampler(
                UniformRandomSampler(
                    name=f"{obj.name}_sampler",
                    mujoco_objects=obj,
                    x_range=xy_range,
                    y_range=xy_range,
                    rotation=rotation,
                    rotation_axis="z",
                    ensure_object_boundary_in_range=False,
                    ensure_valid_placement=True,
                    reference_pos=self.table_offset,
                    z_offset=0.001,
                    rng=self.rng,
                )
            )
        self.model = ManipulationTask(
            mujoco_arena=arena,
            mujoco_robots=[r.robot_model for r in self.robots],
            mujoco_objects=[self.base, self.piece_1, self.piece_2],
        )

    def _setup_references(self) -> None:
        super()._setup_references()
        self.obj_body_id = {obj.name: self.sim.model.body_name2id(obj.root_body) for obj in (self.base, self.piece_1, self.piece_2)}

    def _setup_observables(self):
        observables = super()._setup_observables()
        if not self.use_object_obs:
            return observables
        sensors = []
        for name in ("base", "piece_1", "piece_2"):
            sensors += self._pose_sensors(name)
        arm_prefixes = self._get_arm_prefixes(self.robots[0], include_robot_name=False)
        full_prefixes = self._get_arm_prefixes(self.robots[0])
        sensors += [
            self._get_obj_eef_sensor(full_pf, f"{name}_pos", f"{arm_pf}gripper_to_{name}_pos", "object")
            for arm_pf, full_pf in zip(arm_prefixes, full_prefixes)
            for name in ("piece_1", "piece_2")
        ]
        for s in sensors:
            observables[s.__name__] = Observable(name=s.__name__, sensor=s, sampling_rate=self.control_freq)
        return observables

    def _pose_sensors(self, name: str) -> list:
        """``{name}_pos`` (3,) and ``{name}_quat`` (4,) xyzw of a piece's body in the world."""
        body = self.obj_body_id[name]

        @sensor(modality="object")
        def pos(obs_cache):
            return np.array(self.sim.data.body_xpos[body])

        @sensor(modality="object")
        def quat(obs_cache):
            return convert_quat(np.array(self.sim.data.body_xquat[body]), to="xyzw")

        pos.__name__, quat.__name__ = f"{name}_pos", f"{name}_quat"
        return [pos, quat]

    def _reset_internal(self) -> None:
        super()._reset_internal()
        if not self.deterministic_reset:
            for pos, quat, obj in self.placement_initializer.sample().values():
                self.sim.data.set_joint_qpos(obj.joints[0], np.concatenate([np.array(pos), np.array(quat)]))

    # ------------------------------------------------------------------ task
    def reward(self, action=None) -> float:
        """Sparse: ``reward_scale`` on success, else 0."""
        return float(self._check_success()) * (self.reward_scale or 1.0)

    def _position(self, name: str) -> np.ndarray:
        return np.array(self.sim.data.body_xpos[self.obj_body_id[name]])

    def _grasped(self, obj: CompositeObject) -> bool:
        return bool(self._check_grasp(gripper=self.robots[0].gripper, object_geoms=obj.contact_geoms))

    def _check_first_piece_is_assembled(self) -> bool:
        """Piece 1 within ``XY_THRESHOLD`` of the base in x-y and not grasped."""
        near = np.linalg.norm(self._position("piece_1")[:2] - self._position("base")[:2]) < self.XY_THRESHOLD
        return bool(near and not self._grasped(self.piece_1))

    def _check_second_piece_is_assembled(self) -> bool:
        """Piece 1 assembled, piece 2 within ``XY_THRESHOLD`` of piece 1 in x-y, its centre within
        ``Z_THRESHOLD`` of ``base_z + 4 * piece_2 unit``, and piece 2 not grasped."""
        p1, p2, base = self._position("piece_1"), self._position("piece_2"), self._position("base")
        z_goal = base[2] + 4 * PIECE_2_UNIT
        return bool(
            self._check_first_piece_is_assembled()
            and np.linalg.norm(p2[:2] - p1[:2]) < self.XY_THRESHOLD
            and abs(p2[2] - z_goal) < self.Z_THRESHOLD
            and not self._grasped(self.piece_2)
        )

    def _get_partial_task_metrics(self) -> dict[str, bool]:
        return {"first_piece_assembled": self._check_first_piece_is_assembled(), "task": self._check_second_piece_is_assembled()}

    def _check_success(self) -> bool:
        return self._check_second_piece_is_assembled()


__all__ = ["ThreePieceAssembly_D0", "block_object"]

