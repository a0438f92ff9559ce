"""A policy wrapped for closed-loop control: one observation frame in, one action chunk out.

The simulator's evaluation runner, the training loop's rollouts and the policy server all drive
policies through this one class, so observation history and preprocessing cannot drift apart.

A *frame* is the latest observation of ONE robot as numpy arrays in the project's keys:
``image`` (H, W, 3) uint8, ``eef_pos`` (3,), ``eef_quat`` (4,) xyzw, ``gripper_qpos`` (2,).
"""

from __future__ import annotations

import inspect
from collections import deque
from collections.abc import Callable
from typing import Protocol

import numpy as np
import torch

from isp.policies.base import OBS_KEYS, Policy

FRAME_KEYS = ("image", *OBS_KEYS)


class Agent(Protocol):
    """What an evaluation runner drives: reset per episode, then frame -> (k, 10) action chunk.

    While a chunk is executed, the runner hands every intermediate frame to ``observe`` (where the
    agent has one), so an agent with an observation history sees consecutive control steps, as in
    training, rather than one frame per chunk.
    """

    def reset(self) -> None: ...

    def act(self, frame: dict[str, np.ndarray]) -> np.ndarray: ...

    def observe(self, frame: dict[str, np.ndarray]) -> None: ...


class PolicyAgent:
    """Keeps the last ``n_obs_steps`` frames (the first frame repeated at an episode start),
    stacks them into the policy's observation layout and returns its ``n_action_steps`` actions.

    ``camera`` (e.g. the checkpoint's :class:`isp.data.camera.CameraPipeline`) maps every frame's raw
    image to the resolution the policy was trained on before it enters the history."""

    def __init__(
        self,
        policy: Policy,
        device: str | torch.device = "cpu",
        camera: Callable[[np.ndarray], np.ndarray] | None = None,
    ):
        self.policy = policy.to(device).eval()
        self.device = torch.device(device)
        self.camera = camera
        self.history: deque[dict[str, np.ndarray]] = deque(maxlen=policy.config.n_obs_steps)

    def reset(self) -> None:
        self.history.clear()
        self.policy.reset()

    def observation(self) -> dict[str, torch.Tensor]:
        """The stacked history as a batch of one: image (1, T, 3, H, W) uint8, others (1, T, d) float32."""
        frames = list(self.history)
        frames = [frames[0]] * (self.history.maxlen - len(frames)) + frames
        image = np.stack([f["image"] for f in frames])  # (T, H, W, 3)
        obs = {"image": torch.from_numpy(np.ascontiguousarray(image.transpose(0, 3, 1, 2)))[None]}
        for key in OBS_KEYS:
            obs[key] = torch.from_numpy(np.stack([f[key] for f in frames]).astype(np.float32))[None]
        return {k: v.to(self.device, non_blocking=True) for k, v in obs.items()}

    def observe(self, frame: dict[str, np.ndarray]) -> None:
        """Append a frame (its image through ``camera``) to the history without running the policy."""
        check_frame(frame)
        if self.camera is not None:
            frame = dict(frame, image=self.camera(frame["image"]))
        self.history.append(frame)

    def act(self, frame: dict[str, np.ndarray]) -> np.ndarray:
        """Append ``frame`` and return the policy's next (n_action_steps, 10) actions."""
        self.observe(frame)
        with torch.inference_mode():
            action = self.policy.predict_action(self.observation())
        return action[0].float().cpu().numpy()


def takes_generator(policy: Policy) -> bool:
    """Whether ``policy.predict_action`` accepts ``generator=`` (deterministic sampling)."""
    return "generator" in inspect.signature(policy.predict_action).parameters


class SeededAgent(PolicyAgent):
    """A PolicyAgent whose sampling noise comes from its own ``torch.Generator``, reseeded by
    ``reset(seed)`` (or by the episode seed given to ``bind``); without a seed it samples from
    torch's global generator like PolicyAgent.

    Two SeededAgents fed the same frames after ``reset(s)`` with the same seed return the same
    actions, which is how the networked closed loop is compared with the in-process one.
    """

    def __init__(
        self,
        policy: Policy,
        device: str | torch.device = "cpu",
        camera: Callable[[np.ndarray], np.ndarray] | None = None,
    ):
        super().__init__(policy, device, camera)
        self.generator: torch.Generator | None = None
        self.episode_seed: int | None = None

    def seed(self, seed: int | None) -> None:
        if seed is None:
            self.generator = None
            return
        if not takes_generator(self.policy):
            raise ValueError(
                f"policy {self.policy.name!r}: predict_action takes no generator, so sampling cannot be seeded"
            )
        self.generator = torch.Generator(device=self.device).manual_seed(int(seed))

    def bind(self, env: object, seed: int) -> None:
        """Evaluation-runner hook: the episode's seed, used to seed sampling at the next ``reset()``."""
        self.episode_seed = int(seed)

    def reset(self, seed: int | None = None) -> None:
        """Clear the history; sample with ``seed``, else the bound episode seed, else unseeded."""
        super().reset()
        self.seed(self.episode_seed if seed is None else seed)

    def act(self, frame: dict[str, np.ndarray]) -> np.ndarray:
        if self.generator is None:
            return super().act(frame)
        self.observe(frame)
        with torch.inference_mode():
            action = self.policy.predict_action(self.observation(), generator=self.generator)
        return action[0].float().cpu().numpy()


def check_frame(frame: dict[str, np.ndarray]) -> None:
    """ValueError naming the key, shape and dtype of anything that is not a valid frame."""
    missing = [k for k in FRAME_KEYS if k not in frame]
    if missing:
        raise ValueError(f"frame is missing key(s) {missing}; got {sorted(frame)}")
    image = frame["image"]
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(
            f"frame 'image': expected an (H, W, 3) uint8 array, got "
            f"{getattr(image, 'shape', None)} {getattr(image, 'dtype', type(image).__name__)}"
        )
    for key, shape in OBS_KEYS.items():
        value = np.asarray(frame[key])
        if value.shape != shape:
            raise ValueError(f"frame {key!r}: expected shape {shape}, got {value.shape}")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"frame {key!r}: contains NaN or inf")
