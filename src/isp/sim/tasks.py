"""The simulated tasks: MimicGen's initial-state distributions rebuilt on stock robosuite 1.5.

Each task is a robosuite environment class (a stock one, or a small subclass defined here under
MimicGen's class name, so that ``env_args`` of MimicGen files name the same classes) plus
MimicGen's episode horizon. Subclasses of robosuite environments register themselves with
robosuite by class name when this module is imported.

All randomness comes from the environment's own generator ``env.rng`` (seeded per episode by
:class:`isp.sim.env.SimEnv`), never from numpy's global state.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from robosuite.environments.manipulation.nut_assembly import NutAssemblySquare
from robosuite.environments.manipulation.pick_place import PickPlace
from robosuite.environments.manipulation.stack import Stack
from robosuite.models.objects import BoxObject
from robosuite.utils.mjcf_utils import CustomMaterial
from robosuite.utils.observables import Observable, sensor
from robosuite.utils.placement_samplers import (
    SequentialCompositeSampler,
    UniformRandomSampler,
)
from robosuite.utils.transform_utils import convert_quat

from isp.errors import ConfigError
from isp.sim.tabletop import set_yaw_pose, yaw_pose

TABLE_TOP = np.array((0.0, 0.0, 0.8))


def _cube_sampler(half_range: float, rotation: tuple[float, float], z_offset: float = 0.01) -> UniformRandomSampler:
    """Every cube uniform in [-half_range, half_range]^2 about the table centre, z-rotation in ``rotation``."""
    return UniformRandomSampler(
        name="ObjectSampler",
        x_range=(-half_range, half_range),
        y_range=(-half_range, half_range),
        rotation=rotation,
        rotation_axis="z",
        ensure_object_boundary_in_range=False,
        ensure_valid_placement=True,
        reference_pos=TABLE_TOP,
        z_offset=z_offset,
    )


class Stack_D1(Stack):
    """Stack (red cube A on green cube B), both cubes uniform in +-0.20 m with any z-rotation."""

    def __init__(self, **kwargs: Any):
        if "placement_initializer" in kwargs:
            raise ConfigError("Stack_D1 defines its own placement initializer")
        super().__init__(placement_initializer=_cube_sampler(0.20, (0.0, 2 * np.pi)), **kwargs)

    def _check_cubeA_lifted(self, margin: float = 0.04) -> bool:
        return bool(self.sim.data.body_xpos[self.cubeA_body_id][2] > self.table_offset[2] + margin)

    def _check_success(self) -> bool:
        """A lifted, touching B and not grasped (MimicGen's stacking test)."""
        grasping = self._check_grasp(gripper=self.robots[0].gripper, object_geoms=self.cubeA)
        return (not grasping) and self._check_cubeA_lifted() and self.check_contact(self.cubeA, self.cubeB)


class StackThree_D1(Stack_D1):
    """Stack A (red, 2 cm) on B (green, 2.5 cm), then C (blue, 2 cm) on A; all three in +-0.20 m."""

    def _load_model(self) -> None:
        super()._load_model()
        tex = {"type": "cube"}
        mat = {"texrepeat": "1 1", "specular": "0.4", "shininess": "0.1"}
        bluewood = CustomMaterial(texture="WoodBlue", tex_name="bluewood", mat_name="bluewood_mat", tex_attrib=tex, mat_attrib=mat)
        self.cubeC = BoxObject(name="cubeC", size_min=[0.02] * 3, size_max=[0.02] * 3, rgba=[0, 0, 1, 1], material=bluewood)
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


class Square_D2(NutAssemblySquare):
    """Square nut onto its peg; nut uniform in +-0.25 m (any z-rotation), the peg uniform in +-0.25 m
    with z-rotation in [0, pi/2], re-drawn at every reset; the round peg is moved out of the scene.

    The peg pose is part of the model, not of the MuJoCo state: it is drawn from ``env.rng`` (so a
    seed reproduces it) and exposed as ``peg_pose`` / settable with :meth:`set_peg_pose`.
    """

    NUT_RANGE = 0.25
    PEG_RANGE = 0.25
    PEG_ROTATION = (0.0, np.pi / 2)
    REFERENCE = np.array((0.0, 0.0, 0.82))
    PEG_HALF_DIAGONAL = float(np.hypot(0.016, 0.016))  # the square peg's box is 0.032 x 0.032 m

    def __init__(self, **kwargs: Any):
        if "placement_initializer" in kwargs:
            raise ConfigError("Square_D2 defines its own placement initializer")
        sampler = SequentialCompositeSampler(name="ObjectSampler")
        for name, y_range in (("SquareNut", (-self.NUT_RANGE, self.NUT_RANGE)), ("RoundNut", (-1.1, -1.0))):
            sampler.append_sampler(
                UniformRandomSampler(
                    name=f"{name}Sampler",
                    x_range=(-self.NUT_RANGE, self.NUT_RANGE),
                    y_range=y_range,
                    rotation=(0.0, 2 * np.pi),
                    rotation_axis="z",
                    ensure_object_boundary_in_range=False,
                    ensure_valid_placement=True,
                    reference_pos=self.REFERENCE,
                    z_offset=0.02,
                )
            )
        super().__init__(placement_initializer=sampler, **kwargs)

    @property
    def peg_pose(self) -> np.ndarray:
        """(4,) [x, y, z, yaw] of the square peg (peg1) in the world."""
        return yaw_pose(self.sim.model, self.sim.model.body_name2id("peg1"))

    def set_peg_pose(self, pose: np.ndarray) -> None:
        """Move the square peg to (4,) [x, y, z, yaw] and the round peg out of the scene."""
        model = self.sim.model
        set_yaw_pose(model, model.body_name2id("peg1"), np.asarray(pose))
        model.body_pos[model.body_name2id("peg2")][:2] = (-10.0, 0.0)
        self.sim.forward()

    def episode_task_state(self) -> dict[str, np.ndarray]:
        """Episode randomness outside the MuJoCo state (see ``SimEnv.task_state``)."""
        return {"peg_pose": self.peg_pose}

    def set_episode_task_state(self, state: dict[str, np.ndarray]) -> None:
        if set(state) != {"peg_pose"}:
            raise ConfigError(f"Square_D2 task state needs exactly 'peg_pose', got keys {sorted(state)}")
        self.set_peg_pose(state["peg_pose"])

    def _reset_internal(self) -> None:
        """Stock reset (places the nuts, hides the round one), then draw the peg and re-draw the
        square nut while it would overlap the peg."""
        super()._reset_internal()
        z = self.sim.model.body_pos[self.sim.model.body_name2id("peg1")][2]
        if self.deterministic_reset:
            return
        peg = np.array(
            [
                self.REFERENCE[0] + self.rng.uniform(-self.PEG_RANGE, self.PEG_RANGE),
                self.REFERENCE[1] + self.rng.uniform(-self.PEG_RANGE, self.PEG_RANGE),
                z,
                self.rng.uniform(*self.PEG_ROTATION),
            ]
        )
        self.set_peg_pose(peg)
        nut = self.nuts[0]
        clearance = self.PEG_HALF_DIAGONAL + nut.horizontal_radius
        pos = self.sim.data.get_joint_qpos(nut.joints[0])[:3]
        for _ in range(5000):
            if np.linalg.norm(pos[:2] - peg[:2]) > clearance:
                break
            pos, quat, _ = self.placement_initializer.sample()[nut.name]
            self.sim.data.set_joint_qpos(nut.joints[0], np.concatenate([np.array(pos), np.array(quat)]))
        else:  # pragma: no cover - the ranges make this practically impossible
            raise RuntimeError("Square_D2: could not place the nut away from the peg")
        self.sim.forward()


class PickPlace_D0(PickPlace):
    """PickPlace with all four objects, each z-rotated in [0, pi/2] at the start (MimicGen D0)."""

    def __init__(self, **kwargs: Any):
        if "z_rotation" in kwargs:
            raise ConfigError("PickPlace_D0 fixes z_rotation to (0, pi/2)")
        super().__init__(z_rotation=(0.0, np.pi / 2), **kwargs)


@dataclass(frozen=True)
class TaskSpec:
    """A task name of the project -> the robosuite class, MimicGen's horizon and extra kwargs."""

    name: str
    env_name: str
    horizon: int
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    tier: int = 1
    module: str = "isp.sim.tasks"  # the module that defines (and so registers) the robosuite class


TASKS: dict[str, TaskSpec] = {
    spec.name: spec
    for spec in (
        TaskSpec("lift", "Lift", 400),
        TaskSpec("stack_d1", "Stack_D1", 400),
        TaskSpec("stack_three_d1", "StackThree_D1", 400),
        TaskSpec("square_d2", "Square_D2", 400),
        TaskSpec("nut_assembly_d0", "NutAssembly", 500),
        TaskSpec("pick_place_d0", "PickPlace_D0", 1000),
        TaskSpec("threading_d0", "Threading_D0", 400, tier=2, module="isp.sim.tasks_threading"),
        TaskSpec("three_piece_assembly_d0", "ThreePieceAssembly_D0", 500, tier=2, module="isp.sim.tasks_three_piece"),
        TaskSpec("hammer_cleanup_d1", "HammerCleanup_D1", 500, tier=2, module="isp.sim.tasks_hammer"),
        TaskSpec("coffee_d2", "Coffee_D2", 400, tier=2, module="isp.sim.tasks_coffee"),
        TaskSpec("mug_cleanup_d1", "MugCleanup_D1", 500, tier=2, module="isp.sim.tasks_mug"),
        TaskSpec(
            "coffee_preparation_d1", "CoffeePreparation_D1", 800, tier=2, module="isp.sim.tasks_coffee_preparation"
        ),
        TaskSpec("kitchen_d1", "Kitchen_D1", 800, tier=2, module="isp.sim.tasks_kitchen"),
    )
}


def register_tasks() -> None:
    """Import every module that defines a task's robosuite class (robosuite registers classes by name)."""
    for module in sorted({spec.module for spec in TASKS.values()}):
        importlib.import_module(module)


def task_spec(name: str) -> TaskSpec:
    if name not in TASKS:
        raise ConfigError(f"unknown task {name!r}; known tasks: {', '.join(TASKS)}")
    return TASKS[name]


def task_for_env_name(env_name: str) -> TaskSpec:
    """The task whose robosuite class is ``env_name`` (e.g. from a dataset's env_args)."""
    for spec in TASKS.values():
        if spec.env_name == env_name:
            return spec
    raise ConfigError(
        f"environment {env_name!r} is not one of the project's tasks "
        f"({', '.join(f'{s.env_name} ({s.name})' for s in TASKS.values())})"
    )
