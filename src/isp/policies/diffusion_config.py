"""The config of every diffusion policy, :class:`DiffusionConfig` (objective, noise schedule, sampler,
U-Net sizes, action frame, what the encoder sees of the hand's position), its allowed values, and
:data:`CPU_OBSERVATION`, what every ``cpu`` preset sees and predicts. The sampler and the policy base
it configures are :mod:`isp.policies.diffusion_base`.
"""

from __future__ import annotations

import dataclasses

from isp.errors import ConfigError
from isp.policies.config import PolicyConfig

OBJECTIVES = ("diffusion", "flow_matching")
SAMPLERS = ("ddim", "ddpm")
FLOW_INTEGRATORS = ("euler", "midpoint")
ACTION_FRAMES = ("world", "eef_offset", "gripper")
BETA_SCHEDULES = ("squaredcos_cap_v2", "linear", "scaled_linear")
PREDICTION_TYPES = ("epsilon", "sample")
#: what the observation encoder sees of the hand's positions (``DiffusionConfig.observed_position``)
OBSERVED_POSITIONS = ("absolute", "motion", "none")
#: what every ``cpu`` preset sees and predicts (so a study compares networks, not inputs): one
#: observation step without the hand's position, the chunk relative to the current pose, 8 DDIM steps
CPU_OBSERVATION: dict[str, object] = {
    "n_obs_steps": 1,
    "observed_position": "none",
    "action_frame": "eef_offset",
    "num_inference_steps": 8,
}


@dataclasses.dataclass
class DiffusionConfig(PolicyConfig):
    """Fields of every diffusion policy (defaults: Diffusion Policy / the paper).

    Attributes:
        objective: "diffusion" (DDPM training, DDIM / DDPM sampling; the paper) or "flow_matching"
            (the network predicts the velocity of the straight noise-to-chunk path; see the module
            docstring).
        num_train_timesteps: K, the length of the forward (noising) chain; for flow matching the
            scale of the network's step input, k = K t.
        beta_schedule: diffusers name of the beta schedule (diffusion).
        prediction_type: what the network predicts under diffusion: "epsilon" (the noise) or
            "sample" (the clean chunk); flow matching always predicts the velocity.
        clip_sample: clip the predicted clean sample x0 at every sampling step (under flow matching
            the estimate x + (1 - t) v): to [-1, 1], or for an equivariant policy each 3-vector block
            to the ball of radius sqrt(3) holding that box.
        sampler: "ddim" (deterministic, eta = 0) or "ddpm" for ``predict_action`` (diffusion).
        flow_integrator: "euler" or "midpoint" for ``predict_action`` (flow matching).
        num_inference_steps: sampling steps; None means 16 for DDIM and flow matching, K for DDPM.
            Diffusion takes 1 to K, flow matching any number from 1.
        down_dims: channels per level of the temporal U-Net (Diffusion Policy: 256/512/1024).
        kernel_size, n_groups, step_embed_dim: its convolution kernel, GroupNorm groups and
            diffusion-step embedding size.
        action_frame: "world" (the network predicts absolute actions), "eef_offset" (the chunk
            minus the current pose, world axes) or "gripper" (relative to the current gripper
            pose, in its frame); see the module docstring.
        noise_draws: noisy copies (noise and step drawn independently) of every training chunk
            per loss; the observation is encoded once for all of them.
        position_noise: std (metres) of an isotropic Gaussian offset added in training to the eef
            positions the observation encoder sees, one offset per sample shared by its observation
            steps (the motion stays exact); the action frame keeps the true pose. It blurs the
            absolute position, so the policy must find the object in the image instead of recalling
            a demo's path from where the hand is. Isotropic, so the training distribution stays
            invariant under every rotation.
        observed_position: what the observation encoder sees of the eef positions: "absolute" (the
            normalised world positions), "motion" (each step's position minus the last step's:
            the recent motion, not where the hand is) or "none" (zeros). The action frame always
            keeps the true pose. With a fixed start pose the absolute position, a few steps into a
            demo, tells where the demo is heading (in the lift demos it predicts the cube to 2.5 mm
            after 10 steps), a shortcut that lets a policy ignore the image; without it the
            policy can only learn where the object is from the image. Both alternatives are
            invariant to translations and equivariant to rotations, like the positions.
    """

    objective: str = "diffusion"
    num_train_timesteps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"
    prediction_type: str = "epsilon"
    clip_sample: bool = True
    sampler: str = "ddim"
    flow_integrator: str = "euler"
    num_inference_steps: int | None = None
    down_dims: tuple[int, ...] = (256, 512, 1024)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 128
    action_frame: str = "world"
    noise_draws: int = 1
    position_noise: float = 0.0
    observed_position: str = "absolute"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.objective not in OBJECTIVES:
            raise ConfigError(f"config key 'objective': {self.objective!r} is not one of {', '.join(OBJECTIVES)}")
        if self.flow_integrator not in FLOW_INTEGRATORS:
            raise ConfigError(
                f"config key 'flow_integrator': {self.flow_integrator!r} is not one of {', '.join(FLOW_INTEGRATORS)}"
            )
        if self.action_frame not in ACTION_FRAMES:
            raise ConfigError(
                f"config key 'action_frame': {self.action_frame!r} is not one of {', '.join(ACTION_FRAMES)}"
            )
        if self.prediction_type not in PREDICTION_TYPES:
            raise ConfigError(
                f"prediction_type {self.prediction_type!r}: expected one of {', '.join(PREDICTION_TYPES)}"
            )
        if self.sampler not in SAMPLERS:
            raise ConfigError(f"sampler {self.sampler!r}: expected one of {', '.join(SAMPLERS)}")
        if self.beta_schedule not in BETA_SCHEDULES:
            raise ConfigError(f"beta_schedule {self.beta_schedule!r}: expected one of {', '.join(BETA_SCHEDULES)}")
        if self.observed_position not in OBSERVED_POSITIONS:
            raise ConfigError(
                f"observed_position {self.observed_position!r}: expected one of {', '.join(OBSERVED_POSITIONS)}"
            )
        if self.position_noise > 0.0 and self.observed_position != "absolute":
            raise ConfigError(
                "position_noise blurs absolute positions; it needs observed_position='absolute', "
                f"got {self.observed_position!r}"
            )
        if not self.position_noise >= 0.0:
            raise ConfigError(f"position_noise must be >= 0 (metres), got {self.position_noise}")
        if self.noise_draws < 1:
            raise ConfigError(f"noise_draws must be >= 1, got {self.noise_draws}")
        if self.num_train_timesteps < 1:
            raise ConfigError(f"num_train_timesteps must be >= 1, got {self.num_train_timesteps}")
        steps = self.num_inference_steps
        if steps is not None and self.objective == "flow_matching" and steps < 1:
            raise ConfigError(f"num_inference_steps must be >= 1, got {steps}")
        if steps is not None and self.objective == "diffusion" and not 1 <= steps <= self.num_train_timesteps:
            raise ConfigError(f"num_inference_steps must be in [1, {self.num_train_timesteps}], got {steps}")

    @property
    def sampling_method(self) -> str:
        """What ``predict_action`` samples with: ``sampler`` (diffusion) or ``flow_integrator`` (flow matching)."""
        return self.flow_integrator if self.objective == "flow_matching" else self.sampler

    @property
    def inference_steps(self) -> int:
        """The number of sampling steps ``predict_action`` runs."""
        if self.num_inference_steps is not None:
            return self.num_inference_steps
        return self.num_train_timesteps if self.sampling_method == "ddpm" else 16
