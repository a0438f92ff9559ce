"""One robosuite task seen through the eye-in-hand camera, in the project's observation/action layout.

* Panda, operational-space controller taking ABSOLUTE poses in the WORLD frame:
  robosuite action (7,) = [position (3), rotation vector (3), gripper (-1 open, +1 close)].
  The project's action (10,) = [position, R[:, 0], R[:, 1], gripper] is converted to it at the
  last moment (:func:`to_env_action`); the controller targets the gripper's grip site.
* A frame (what a policy sees, see ``isp.policies.agent``): ``image`` (H, W, 3) uint8 upright,
  ``eef_pos`` (3,) grip-site position, ``eef_quat`` (4,) xyzw grip-site orientation (robosuite's
  ``robot0_eef_quat_site``: the frame the controller targets, so proprioception and actions agree;
  robosuite's ``robot0_eef_quat`` is the hand body, a fixed rotation away), ``gripper_qpos`` (2,).
* The eye-in-hand camera is moved to (0.09, 0, 0.03) in the hand with a 130-degree vertical field
  of view (the paper's data); images are 84x84 by default (224 optional).
* Fast headless rendering: no shadows, no reflections, no multisampling, offscreen buffer sized
  to the image.
* Episodes are reproducible from a seed: ``reset(seed)`` re-seeds the environment's generator,
  which drives the robot's initial joint noise and every object placement.
"""

from __future__ import annotations

import copy
import json
import logging
import os
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

import mujoco
import numpy as np

from isp.errors import ConfigError
from isp.geometry.actions import from_rotvec_action as from_env_action
from isp.geometry.actions import to_rotvec_action as to_env_action
from isp.geometry.rotations import matrix_to_rot6d

CAMERA = "robot0_eye_in_hand"
SCENE_CAMERA = "agentview"  # the third-person view of videos (SimEnv.scene_image)
IMAGE_KEY = f"{CAMERA}_image"
DEFAULT_CAMERA_POS = (0.09, 0.0, 0.03)
DEFAULT_FOVY = 130.0
CONTROL_FREQ = 20
# seed used to build the model (model-level randomness is then the same in every process)
MODEL_SEED = 0


def _import_robosuite():
    """Import robosuite quietly, with upright (OpenCV-convention) images, and register our tasks."""
    logging.getLogger("robosuite_logs").setLevel(logging.ERROR)
    import robosuite
    from robosuite import macros

    macros.IMAGE_CONVENTION = "opencv"
    logging.getLogger("robosuite_logs").setLevel(logging.ERROR)
    from isp.sim.tasks import register_tasks

    register_tasks()

    return robosuite


def absolute_controller_config() -> dict[str, Any]:
    """Robosuite's default Panda controller, switched to absolute poses in the world frame."""
    from robosuite.controllers import load_composite_controller_config

    config = load_composite_controller_config(robot="Panda")
    arm = config["body_parts"]["right"]
    arm["input_type"] = "absolute"
    arm["input_ref_frame"] = "world"
    return config


def pose_to_action(pos: np.ndarray, rotation: np.ndarray, gripper: float) -> np.ndarray:
    """Position (3,), rotation matrix (3, 3), gripper -> (10,) action."""
    return np.concatenate([pos, matrix_to_rot6d(np.asarray(rotation, dtype=np.float64)), [gripper]])


class SimEnv:
    """A seeded robosuite task with the eye-in-hand camera, speaking the project's frames and actions.

    ``reset(seed) -> frame``; ``step(action (10,)) -> (frame, reward, done, info)`` where ``done`` is
    success or the end of the task's horizon and ``info`` has ``success`` and ``env_action`` (7,).
    """

    def __init__(
        self,
        task: str,
        image_size: int = 84,
        seed: int | None = None,
        camera_fovy: float = DEFAULT_FOVY,
        camera_pos: tuple[float, float, float] = DEFAULT_CAMERA_POS,
        horizon: int | None = None,
        render: bool = True,
        scene_size: int = 0,
    ):
        from isp.sim.tasks import task_spec

        if int(image_size) < 8:
            raise ConfigError(f"image_size must be at least 8 pixels, got {image_size}")
        self.spec = task_spec(task)
        self.task = task
        self.image_size = int(image_size)
        self.camera_fovy = float(camera_fovy)
        self.camera_pos = tuple(float(v) for v in camera_pos)
        self.horizon = int(horizon if horizon is not None else self.spec.horizon)
        self.render = bool(render)
        if scene_size and (not self.render or int(scene_size) < 8):
            raise ConfigError(f"scene_size {scene_size}: a scene view needs render=True and at least 8 pixels")
        self.scene_size = int(scene_size)
        self.seed = seed
        robosuite = _import_robosuite()
        self.env_kwargs = robosuite_kwargs(task, self.image_size, self.horizon, self.render)
        self.env = robosuite.make(self.spec.env_name, **copy.deepcopy(self.env_kwargs))
        self._configure()
        self.timestep = 0
        self.last_obs: dict[str, np.ndarray] = {}

    # ------------------------------------------------------------------ set-up
    def _configure(self) -> None:
        """Camera pose and field of view, fast render settings, placement samplers on env.rng."""
        model = self.env.sim.model
        cam = model.camera_name2id(CAMERA)
        model.cam_pos[cam] = self.camera_pos
        model.cam_fovy[cam] = self.camera_fovy
        model.vis.quality.offsamples = 0
        for sampler in _samplers(getattr(self.env, "placement_initializer", None)):
            sampler.rng = self.env.rng
        context = self.env.sim._render_context_offscreen
        if context is not None:
            # re-creates the GL buffers with the settings above, sized to the image (or the scene view)
            context.con.free()
            model.vis.global_.offwidth = max(self.image_size, self.scene_size)
            model.vis.global_.offheight = max(self.image_size, self.scene_size)
            context._set_mujoco_context_and_buffers()
            context.scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            context.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0

    @property
    def robosuite_env(self):
        return self.env

    @property
    def arm_controller(self):
        return self.env.robots[0].part_controllers["right"]

    def env_args(self) -> dict[str, Any]:
        """robomimic-style ``env_args`` that rebuild this environment (see :func:`env_args_for`)."""
        return env_args_for(self.task, self.image_size, self.camera_fovy, self.camera_pos, self.horizon, self.render)

    # ------------------------------------------------------------------ episodes
    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """Start an episode; the same seed gives the same initial state in any process."""
        if seed is None:
            seed = self.seed
        if seed is not None:
            self.env.rng.bit_generator.state = np.random.default_rng(int(seed)).bit_generator.state
        self.last_obs = self.env.reset()
        self.timestep = 0
        return self.frame(self.last_obs)

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, dict[str, Any]]:
        """Apply one (10,) absolute action."""
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (10,) or not np.all(np.isfinite(action)):
            raise ValueError(f"action: expected a finite (10,) array, got shape {action.shape}")
        return self.step_env(to_env_action(action))

    def step_env(self, env_action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, dict[str, Any]]:
        """Apply one (7,) robosuite action [pos, rotvec, gripper]."""
        self.last_obs, reward, _, _ = self.env.step(np.asarray(env_action, dtype=np.float64))
        self.timestep += 1
        success = self.is_success()
        done = success or self.timestep >= self.horizon
        return self.frame(self.last_obs), float(reward), done, {"success": success, "env_action": env_action}

    def is_success(self) -> bool:
        return bool(self.env._check_success())

    def frame(self, obs: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
        """The project's frame from robosuite's observation dict."""
        obs = self.last_obs if obs is None else obs
        frame = {
            "eef_pos": np.asarray(obs["robot0_eef_pos"], dtype=np.float64).copy(),
            "eef_quat": np.asarray(obs["robot0_eef_quat_site"], dtype=np.float64).copy(),
            "gripper_qpos": np.asarray(obs["robot0_gripper_qpos"], dtype=np.float64).copy(),
        }
        if self.render:
            frame["image"] = np.ascontiguousarray(obs[IMAGE_KEY])
        return frame

    def scene_image(self) -> np.ndarray:
        """(scene_size, scene_size, 3) uint8 upright view of the table from robosuite's ``agentview``
        camera (for videos: whether a cube was lifted or a stack made, which the wrist view cannot
        show); rendered on demand, never part of a frame."""
        if not self.scene_size:
            raise ConfigError("this environment was built without a scene view (scene_size=0)")
        size = self.scene_size
        return np.ascontiguousarray(
            self.env.sim.render(camera_name=SCENE_CAMERA, width=size, height=size, depth=False)[::-1]
        )

    def eef_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Current grip-site position (3,) and rotation matrix (3, 3) in the world."""
        site = self.env.robots[0].eef_site_id["right"]
        data = self.env.sim.data
        return np.array(data.site_xpos[site]), np.array(data.site_xmat[site]).reshape(3, 3)

    def current_action(self, gripper: float = -1.0) -> np.ndarray:
        """(10,) action that holds the current pose."""
        pos, rot = self.eef_pose()
        return pose_to_action(pos, rot, gripper)

    # ------------------------------------------------------------------ states
    def get_state(self) -> np.ndarray:
        """Flattened MuJoCo state [time, qpos, qvel] (robomimic's ``states``)."""
        return np.array(self.env.sim.get_state().flatten())

    def task_state(self) -> dict[str, np.ndarray]:
        """Model-level episode randomness that the MuJoCo state does not hold (e.g. Square D2's peg): the
        task's ``episode_task_state()``, restored by :meth:`reset_to` through ``set_episode_task_state``."""
        getter = getattr(self.env, "episode_task_state", None)
        return {key: np.asarray(value) for key, value in getter().items()} if getter else {}

    def reset_to(self, state: np.ndarray, task_state: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
        """Set the simulator to a flattened state (and task state), re-initialise the controller."""
        if task_state:
            setter = getattr(self.env, "set_episode_task_state", None)
            if setter is None:
                raise ConfigError(f"task {self.task!r} has no model-level task state, got keys {sorted(task_state)}")
            setter({key: np.asarray(value) for key, value in task_state.items()})
        self.env.sim.set_state_from_flattened(np.asarray(state, dtype=np.float64))
        self.env.sim.forward()
        for robot in self.env.robots:
            robot.composite_controller.reset()
        self.env._obs_cache = {}
        self.last_obs = self.env._get_observations(force_update=True)
        return self.frame(self.last_obs)

    def close(self) -> None:
        try:
            self.env.close()
        except Exception:  # pragma: no cover - best effort at interpreter shutdown
            pass

    def __enter__(self) -> SimEnv:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def robosuite_kwargs(
    task: str, image_size: int = 84, horizon: int | None = None, render: bool = True
) -> dict[str, Any]:
    """The keyword arguments of ``robosuite.make`` for a task (absolute world-frame OSC, sparse reward,
    no hard resets; episode ends are handled by :class:`SimEnv`)."""
    from isp.sim.tasks import task_spec

    spec = task_spec(task)
    _import_robosuite()
    kwargs: dict[str, Any] = dict(
        robots="Panda",
        controller_configs=absolute_controller_config(),
        has_renderer=False,
        has_offscreen_renderer=render,
        use_camera_obs=render,
        use_object_obs=True,
        reward_shaping=False,
        control_freq=CONTROL_FREQ,
        horizon=int(horizon if horizon is not None else spec.horizon),
        ignore_done=True,
        hard_reset=False,
        seed=MODEL_SEED,
        **spec.env_kwargs,
    )
    if render:
        kwargs.update(
            camera_names=[CAMERA], camera_heights=int(image_size), camera_widths=int(image_size), camera_depths=False
        )
    return kwargs


def env_args_for(
    task: str,
    image_size: int = 84,
    camera_fovy: float = DEFAULT_FOVY,
    camera_pos: tuple[float, float, float] = DEFAULT_CAMERA_POS,
    horizon: int | None = None,
    render: bool = True,
) -> dict[str, Any]:
    """robomimic-style ``env_args`` (env_name, type 1 = robosuite, env_kwargs) plus an ``isp`` entry
    with what robosuite's kwargs cannot say (the task, camera pose and field of view, frames)."""
    from isp.sim.tasks import task_spec

    spec = task_spec(task)
    horizon = int(horizon if horizon is not None else spec.horizon)
    return {
        "env_name": spec.env_name,
        "type": 1,
        "env_version": _robosuite_version(),
        "env_kwargs": robosuite_kwargs(task, image_size, horizon, render),
        "isp": {
            "task": task,
            "image_size": int(image_size),
            "camera": CAMERA,
            "camera_pos": [float(v) for v in camera_pos],
            "camera_fovy": float(camera_fovy),
            "horizon": horizon,
            "image_convention": "opencv (upright)",
            "actions": "absolute world-frame grip-site pose: [pos, rotvec, gripper] (7); actions_10d [pos, R[:,0], R[:,1], gripper]",
            "eef_quat": "robot0_eef_quat is the grip-site (controller-frame) orientation, xyzw; robot0_eef_quat_hand the hand body",
        },
    }


def _samplers(sampler) -> list:
    """The sampler and all samplers nested in it (SequentialCompositeSampler)."""
    if sampler is None:
        return []
    found = [sampler]
    for child in getattr(sampler, "samplers", {}).values():
        found += _samplers(child)
    return found


def _robosuite_version() -> str:
    import robosuite

    return robosuite.__version__


#: Build a task (``isp.sim.TASKS``) with the eye-in-hand camera: the :class:`SimEnv` constructor.
make_env = SimEnv


def env_kwargs_from_args(env_args: dict[str, Any] | str) -> dict[str, Any]:
    """``make_env`` keyword arguments that rebuild the environment described by ``env_args``."""
    from isp.sim.tasks import task_for_env_name

    if isinstance(env_args, str):
        env_args = json.loads(env_args)
    isp_args = env_args.get("isp") or {}
    if "task" in isp_args:  # written by `isp generate` (a converted file only marks its conversion)
        return dict(
            task=isp_args["task"],
            image_size=int(isp_args["image_size"]),
            camera_fovy=float(isp_args["camera_fovy"]),
            camera_pos=tuple(isp_args["camera_pos"]),
            horizon=int(isp_args["horizon"]),
        )
    # a file written by robosuite/robomimic/MimicGen: same task, the project's camera defaults
    kwargs = env_args.get("env_kwargs", {})
    return dict(task=task_for_env_name(env_args["env_name"]).name, image_size=int(kwargs.get("camera_heights", 84)))


def make_env_from_args(env_args: dict[str, Any] | str, **overrides: Any) -> SimEnv:
    """Rebuild the environment a dataset was recorded in (its ``data.attrs['env_args']``)."""
    kwargs = env_kwargs_from_args(env_args)
    kwargs.update(overrides)
    return make_env(**kwargs)


__all__ = [
    "CAMERA",
    "IMAGE_KEY",
    "SimEnv",
    "absolute_controller_config",
    "env_args_for",
    "env_kwargs_from_args",
    "from_env_action",
    "make_env",
    "make_env_from_args",
    "pose_to_action",
    "robosuite_kwargs",
    "to_env_action",
]
