"""Square D2 (MimicGen): the square nut onto its peg, both nut and peg re-drawn at every reset."""

from __future__ import annotations

from typing import Any

import numpy as np
from robosuite.environments.manipulation.nut_assembly import NutAssemblySquare
from robosuite.utils.placement_samplers import SequentialCompositeSampler, UniformRandomSampler

from isp.errors import ConfigError
from isp.sim.tasks.tabletop import set_yaw_pose, yaw_pose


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
