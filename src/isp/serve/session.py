"""One robot's state on the server: a :class:`PolicyAgent` (observation history) over the shared
model, the camera pipeline in front of it, and an optional seeded generator for its sampling."""

from __future__ import annotations

import inspect
from collections.abc import Callable

import numpy as np
import torch

from isp.data.camera import CameraPipeline
from isp.policies.agent import PolicyAgent
from isp.policies.base import OBS_KEYS, Policy

FLOAT_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))
QUAT_NORM_TOLERANCE = 1e-2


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

    def __init__(self, policy: Policy, device: str | torch.device = "cpu", camera: Callable[[np.ndarray], np.ndarray] | None = None):
        super().__init__(policy, device, camera)
        self.generator: torch.Generator | None = None
        self.episode_seed: int | None = None

    def seed(self, seed: int | None) -> None:
        if seed is None:
            self.generator = None
            return
        if not takes_generator(self.policy):
            raise ValueError(f"policy {self.policy.name!r}: predict_action takes no generator, so sampling cannot be seeded")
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


def validate_frame(frame: dict[str, np.ndarray], camera: CameraPipeline, image_shape: tuple[int, int, int]) -> None:
    """ValueError naming key, shape and dtype for a raw frame the camera + policy cannot take.

    ``image`` must be (H, W, 3) uint8 covering the camera crop, and after the camera at least the
    policy's (h, w); ``eef_pos`` (3,), ``eef_quat`` (4,) unit xyzw, ``gripper_qpos`` (2,) finite floats.
    """
    image = frame["image"]
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"obs 'image': expected an (H, W, 3) uint8 array, got shape {image.shape} dtype {image.dtype}")
    camera.check_input(image.shape, "obs 'image'")
    out_h, out_w = camera.output_size(image.shape[0], image.shape[1])
    _, h, w = image_shape
    if out_h < h or out_w < w:
        raise ValueError(
            f"obs 'image': {image.shape[0]}x{image.shape[1]} gives {out_h}x{out_w} after the camera pipeline "
            f"{camera.to_dict()}, smaller than the policy's {h}x{w}"
        )
    for key, shape in OBS_KEYS.items():
        value = frame[key]
        if value.dtype not in FLOAT_DTYPES or value.shape != shape:
            raise ValueError(f"obs {key!r}: expected a float32/float64 array of shape {shape}, got shape {value.shape} dtype {value.dtype}")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"obs {key!r}: contains NaN or inf ({value.tolist()})")
    norm = float(np.linalg.norm(frame["eef_quat"]))
    if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
        raise ValueError(f"obs 'eef_quat': expected a unit quaternion (x, y, z, w), got norm {norm:.4g}")
