"""The base of every diffusion policy (:class:`DiffusionPolicyBase`): DDPM training and DDPM / DDIM
sampling, or flow matching and its ODE sampling, around any network f_theta(O, x, k) of the
observation, a noisy chunk and a step. (The Diffusion Policy baseline is :mod:`isp.policies.diffusion_policy`.)

Training (Ho et al.): for a normalised action chunk a0, noise eps ~ N(0, I) and a step
k ~ U{0, ..., K-1},

    a_k = sqrt(abar_k) a0 + sqrt(1 - abar_k) eps,     loss = || f_theta(O, a_k, k) - target ||^2,

with target eps (``prediction_type="epsilon"``, the paper and Diffusion Policy) or a0 ("sample":
the network predicts the clean chunk, which weighs every noise level equally in action space).

Sampling: every scheduler step of DDPM ("fixed_small" variance) and of DDIM (eta = 0) is

    epsilon:  eps = f,  x0 = (x - sqrt(1 - abar_t) eps) / sqrt(abar_t)
    sample:   x0 = f,   eps = (x - sqrt(abar_t) x0) / sqrt(1 - abar_t)
    x0 <- clip(x0)
    x  <- c_x0 x0 + c_x x + c_eps eps + sigma z,      z ~ N(0, I),

with per-step coefficients (c_x0, c_x, c_eps, sigma) that only depend on the schedule. ``clip``
(``clip_sample``) is diffusers' box clamp to [-1, 1] for a policy without symmetry and, for one with
a symmetry group H, its rotation-invariant counterpart (every 3-vector block onto the ball of
radius sqrt(3), :func:`~isp.geometry.actions.clip_action_norms`): a box clamp does not commute with
rotations, so wherever it acted an H-equivariant denoiser would sample a chunk that is not. The
schedules (betas, abar, the inference timesteps) come from diffusers' ``DDPMScheduler`` /
``DDIMScheduler``; the coefficients are computed once in float64 from them and cast once per
(device, dtype) to a cached device copy, and all the noise of a sampling run is drawn in one
call before the loop, so the loop does no host-device transfer and no synchronisation
(diffusers' DDPM ``step`` searches its timestep array on every call). The tests check the loop
against diffusers' own ``step`` and count the transfers on a stand-in device.

Flow matching (``objective="flow_matching"``; rectified flow, Liu et al. 2023; Lipman et al. 2023):
the straight path from the noise eps ~ N(0, I) at t = 0 to the clean chunk a0 at t = 1, in the same
normalised action frame, and its velocity as the target,

    x_t = (1 - t) eps + t a0,   t ~ U[0, 1],     loss = || f_theta(O, x_t, K t) - (a0 - eps) ||^2,

the network's step input being k = K t with K = ``num_train_timesteps``: the range [0, K] of the
diffusion steps, so the same sinusoidal step embedding serves (``prediction_type`` is not used).
Sampling integrates dx/dt = v(x, t) from x(0) = the starting noise to t = 1 in n = ``inference_steps``
steps of h = 1/n, t_i = i/n,

    euler:     x <- x + h v(x, t_i)                                   (n network calls)
    midpoint:  x <- x + h v(x + (h/2) v(x, t_i), t_i + h/2)           (2 n calls, second order)

so one Euler step is x(1) = eps + v(eps, 0). With ``clip_sample`` the velocity passes through the
clipped clean-chunk estimate, a0_hat = x + (1 - t) v, v <- (clip(a0_hat) - x) / (1 - t) (every
evaluation has t < 1): the last Euler step then lands on clip(a0_hat), as DDIM's last step lands on
clip(x0). The field is H-equivariant when the network and the clip are, and both integrators
combine its values linearly, so the sampler from noise to chunk is H-equivariant as DDIM's is.

A subclass implements ``encode_obs(obs) -> cond`` (any tensor or structure) and
``denoise_with_cond(cond, noisy_action, timestep) -> eps``; the observation is encoded once
per ``predict_action`` however many denoising steps follow.

``action_frame`` chooses what the network predicts; the data and ``predict_action`` stay absolute
world-frame actions whatever it is:

* "world": the absolute chunk (p, R[:, 0], R[:, 1], g) in normalised units (the paper).
* "eef_offset": the chunk minus the current gripper pose (p_x, R_x), in world axes,

      (p, r0, r1, g) -> (p - p_x, r0 - R_x e0, r1 - R_x e1, g),     inverse: add the pose back.

  Differences of positions and of rotation columns are vectors, so a world rotation acts on them
  as on the absolute chunk and an H-equivariant network stays H-equivariant; the network no
  longer has to carry the current pose from its condition to its output to millimetre precision,
  which is what a small network trained for minutes fails at (it then fits the demos' average).
* "gripper" (the delta-control rows of the paper's Appendix G): relative to the current gripper
  pose, in its frame,

      (p, R, g) -> (R_x^T (p - p_x), R_x^T R, g),     inverse (p', R', g) -> (p_x + R_x p', R_x R', g).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import torch
from diffusers import DDIMScheduler, DDPMScheduler

from isp.errors import ConfigError
from isp.geometry.actions import ACTION_DIM, ROT6D, clip_action_norms, rotate_action
from isp.geometry.rotations import matrix_to_rot6d, quat_to_matrix, rot6d_to_matrix
from isp.nn.unet1d import ConditionalUnet1D
from isp.policies.base import Policy
from isp.policies.diffusion_config import (  # noqa: F401  (CPU_OBSERVATION, ACTION_FRAMES, ...: also imported from here)
    ACTION_FRAMES,
    BETA_SCHEDULES,
    CPU_OBSERVATION,
    FLOW_INTEGRATORS,
    OBJECTIVES,
    OBSERVED_POSITIONS,
    PREDICTION_TYPES,
    SAMPLERS,
    DiffusionConfig,
)


def _translate(action: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
    """(..., 10) actions with ``offset`` (..., 3) added to the positions."""
    return torch.cat([action[..., :3] + offset, action[..., 3:]], -1)


def make_scheduler(config: DiffusionConfig, sampler: str | None = None) -> DDPMScheduler | DDIMScheduler:
    """The diffusers scheduler the config describes (its ``step`` is the reference for our loop)."""
    sampler = sampler or config.sampler
    common = dict(
        num_train_timesteps=config.num_train_timesteps,
        beta_schedule=config.beta_schedule,
        clip_sample=config.clip_sample,
        prediction_type=config.prediction_type,
    )
    if sampler == "ddpm":
        return DDPMScheduler(variance_type="fixed_small", **common)
    if sampler == "ddim":
        return DDIMScheduler(set_alpha_to_one=True, steps_offset=0, **common)
    raise ConfigError(f"sampler {sampler!r}: expected one of {', '.join(SAMPLERS)}")


def sampling_table(config: DiffusionConfig, sampler: str, steps: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Timesteps (n,) int64 and coefficients (n, 6) float64 of the sampling loop.

    Columns: 1/sqrt(abar_t), sqrt(1 - abar_t)/sqrt(abar_t) (for x0), then c_x0, c_x, c_eps, sigma.
    """
    scheduler = make_scheduler(config, sampler)
    scheduler.set_timesteps(steps)
    timesteps = scheduler.timesteps.to(torch.int64)
    abar = scheduler.alphas_cumprod.to(torch.float64)
    rows = []
    for i, t in enumerate(timesteps.tolist()):
        prev = timesteps[i + 1].item() if i + 1 < len(timesteps) else -1
        a_t = abar[t]
        a_prev = abar[prev] if prev >= 0 else torch.tensor(1.0, dtype=torch.float64)
        if sampler == "ddpm":
            alpha = a_t / a_prev
            beta = 1 - alpha
            c_x0 = a_prev.sqrt() * beta / (1 - a_t)
            c_x = alpha.sqrt() * (1 - a_prev) / (1 - a_t)
            c_eps = torch.zeros((), dtype=torch.float64)
            var = ((1 - a_prev) / (1 - a_t) * beta).clamp_min(1e-20)
            sigma = var.sqrt() if t > 0 else torch.zeros((), dtype=torch.float64)
        else:
            c_x0, c_x, c_eps = a_prev.sqrt(), torch.zeros((), dtype=torch.float64), (1 - a_prev).sqrt()
            sigma = torch.zeros((), dtype=torch.float64)
        rows.append(torch.stack([1 / a_t.sqrt(), (1 - a_t).sqrt() / a_t.sqrt(), c_x0, c_x, c_eps, sigma]))
    return timesteps, torch.stack(rows)


class DiffusionPolicyBase(Policy):
    """A policy whose action chunk is sampled by denoising (diffusion) or by integrating a learned
    velocity (flow matching); see the module docstring.

    Subclasses implement :meth:`encode_obs` and :meth:`denoise_with_cond` on NORMALISED inputs
    (positions relative to the normaliser's centre, divided by its scale) and call
    ``super().__init__(config)`` first.
    """

    config: DiffusionConfig

    def __init__(self, config: DiffusionConfig):
        super().__init__(config)
        if not isinstance(config, DiffusionConfig):
            raise ConfigError(f"{type(self).__name__} needs a DiffusionConfig, got {type(config).__name__}")
        abar = make_scheduler(config, "ddpm").alphas_cumprod.to(torch.float64)
        self.register_buffer("sqrt_abar", abar.sqrt().float(), persistent=False)
        self.register_buffer("sqrt_one_minus_abar", (1 - abar).sqrt().float(), persistent=False)
        self.set_sampler(config.sampling_method, config.num_inference_steps)

    def build_unet(self, input_dim: int, cond_dim: int) -> ConditionalUnet1D:
        """The temporal U-Net of ``config`` for (N, horizon, input_dim) sequences and (N, cond_dim) conditions."""
        c = self.config
        return ConditionalUnet1D(input_dim, cond_dim, c.down_dims, c.kernel_size, c.n_groups, c.step_embed_dim)

    # ----- what a subclass provides ----------------------------------------------------------
    def encode_obs(self, obs: dict[str, torch.Tensor]) -> Any:
        """Checked, normalised observation dict -> conditioning (computed once per sample)."""
        raise NotImplementedError

    def denoise_with_cond(self, cond: Any, noisy_action: torch.Tensor, timestep: torch.Tensor) -> torch.Tensor:
        """cond, noisy action (B, horizon, 10), timestep (B,) (the int64 diffusion step k, or the float
        k = K t of flow matching) -> predicted noise (or clean chunk, ``prediction_type="sample"``; or
        velocity under flow matching) (B, horizon, 10)."""
        raise NotImplementedError

    # ----- the action frame (Appendix G) ----------------------------------------------------
    @staticmethod
    def current_pose(obs: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised obs -> position p_x (B, 1, 3) and orientation R_x (B, 1, 3, 3) of the current step."""
        return obs["eef_pos"][:, -1:], quat_to_matrix(obs["eef_quat"][:, -1:])

    @classmethod
    def current_pose_action(cls, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Normalised obs -> the current pose as a 10-D action row (B, 1, 10): [p_x, R_x e0, R_x e1, 0]."""
        p_x, R_x = cls.current_pose(obs)
        return torch.cat([p_x, matrix_to_rot6d(R_x), torch.zeros_like(p_x[..., :1])], -1)

    def action_to_model(self, obs: dict[str, torch.Tensor], action: torch.Tensor) -> torch.Tensor:
        """Normalised obs and world-frame chunk (B, horizon, 10) -> the chunk in ``action_frame``:
        unchanged for "world", minus the current pose for "eef_offset",
        (p, R, g) -> (R_x^T (p - p_x), R_x^T R, g) for "gripper"."""
        frame = self.config.action_frame
        if frame == "world":
            return action
        if frame == "eef_offset":
            return action - self.current_pose_action(obs)
        p_x, R_x = self.current_pose(obs)
        return rotate_action(_translate(action, -p_x), R_x.transpose(-1, -2))

    def action_from_model(self, obs: dict[str, torch.Tensor], action: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`action_to_model`: plus the current pose for "eef_offset",
        (p', R', g) -> (p_x + R_x p', R_x R', g) for "gripper"."""
        frame = self.config.action_frame
        if frame == "world":
            return action
        if frame == "eef_offset":
            return action + self.current_pose_action(obs)
        p_x, R_x = self.current_pose(obs)
        return _translate(rotate_action(action, R_x), p_x)

    # ----- sampler ---------------------------------------------------------------------------
    def set_sampler(self, sampler: str, steps: int | None = None) -> None:
        """Switch ``predict_action`` to ``sampler`` with ``steps`` steps (None: the default of
        :attr:`DiffusionConfig.inference_steps`): "ddim" or "ddpm" under the diffusion objective, the
        integrator "euler" or "midpoint" under flow matching; any other name is a ConfigError.

        The config is updated too, so a checkpoint saved afterwards samples the same way.
        """
        flow = self.config.objective == "flow_matching"
        key, allowed = ("flow_integrator", FLOW_INTEGRATORS) if flow else ("sampler", SAMPLERS)
        if sampler not in allowed:
            raise ConfigError(
                f"set_sampler({sampler!r}): a policy trained with objective {self.config.objective!r} "
                f"samples with one of {', '.join(allowed)}"
            )
        self.config = dataclasses.replace(self.config, num_inference_steps=steps, **{key: sampler})
        self._sampling = None if flow else sampling_table(self.config, sampler, self.config.inference_steps)
        self._sampling_on_device: dict[tuple[torch.device, torch.dtype], tuple[torch.Tensor, torch.Tensor]] = {}

    def sampling_tables(self, device: torch.device, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
        """The diffusion loop's timesteps (n,) and coefficients (n, 6) on ``device``, cast once from float64."""
        if self._sampling is None:
            raise ValueError("a flow-matching policy has no diffusion schedule (its steps are t_i = i / n)")
        key = (torch.device(device), dtype)
        if key not in self._sampling_on_device:
            timesteps, coeffs = self._sampling
            self._sampling_on_device[key] = (timesteps.to(device), coeffs.to(device=device, dtype=dtype))
        return self._sampling_on_device[key]

    # ----- the API ---------------------------------------------------------------------------
    def denoise(self, obs: dict[str, torch.Tensor], noisy_action: torch.Tensor, timestep: torch.Tensor) -> torch.Tensor:
        """The raw network on NORMALISED inputs: obs (B, T, ...) already normalised (images are
        still checked, cropped and scaled), noisy_action (B, horizon, 10), timestep (B,) int
        -> predicted noise (B, horizon, 10)."""
        self._check_action(noisy_action, "noisy_action")
        cond = self.encode_obs(self.encoder_view(self.check_obs(obs)))
        return self.denoise_with_cond(cond, noisy_action, timestep)

    def encoder_view(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Normalised obs -> the obs ``encode_obs`` sees: ``eef_pos`` (B, T, 3) as ``observed_position``
        says (p, p - p[:, -1:] or 0), in training mode plus e ~ N(0, (position_noise / scale)^2 I),
        one e per sample."""
        pos = obs["eef_pos"]
        mode, sigma = self.config.observed_position, self.config.position_noise
        if mode == "motion":
            pos = pos - pos[:, -1:]
        elif mode == "none":
            pos = torch.zeros_like(pos)
        elif self.training and sigma > 0.0:
            pos = pos + torch.randn(pos.shape[0], 1, 3, device=pos.device, dtype=pos.dtype) * (
                sigma / self.normalizer_scale
            )
        else:
            return obs
        return {**obs, "eef_pos": pos}

    def repeat_cond(self, cond: Any, k: int) -> Any:
        """The condition of each of the B samples repeated ``k`` times in place: B -> B k, sample-major
        (the layout of ``action.repeat_interleave(k, 0)``)."""
        return cond.repeat_interleave(k, 0)

    def compute_loss(self, batch: dict[str, Any]) -> torch.Tensor:
        """Mean squared error between the prediction and its target (diffusion: the noise or the clean
        chunk; flow matching: the velocity a0 - eps) over ``noise_draws`` independently noised copies
        of every chunk of the world-unit batch."""
        obs = self.normalize_obs(batch["obs"])
        action = self._check_action(batch["action"], "batch['action']")
        action = self.action_to_model(obs, self.normalize_action(action.to(self.sqrt_abar.dtype)))
        cond = self.encode_obs(self.encoder_view(obs))
        k = self.config.noise_draws
        if k > 1:
            action, cond = action.repeat_interleave(k, 0), self.repeat_cond(cond, k)
        B = action.shape[0]
        noise = torch.randn_like(action)
        if self.config.objective == "flow_matching":
            t = torch.rand(B, 1, 1, device=action.device, dtype=action.dtype)
            noisy, target = (1 - t) * noise + t * action, action - noise
            timestep = self.config.num_train_timesteps * t.view(B)
        else:
            timestep = torch.randint(0, self.config.num_train_timesteps, (B,), device=action.device)
            noisy = (
                self.sqrt_abar[timestep, None, None] * action + self.sqrt_one_minus_abar[timestep, None, None] * noise
            )
            target = noise if self.config.prediction_type == "epsilon" else action
        pred = self.denoise_with_cond(cond, noisy, timestep)
        return torch.nn.functional.mse_loss(pred, target)

    @torch.no_grad()
    def sample(
        self, obs: dict[str, torch.Tensor], generator: torch.Generator | None = None, noise: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Normalised obs (checked) -> normalised action chunk (B, horizon, 10) by the sampler loop (or
        the flow integrator, :meth:`integrate_flow`), in the network's action frame (see
        :meth:`action_to_model`).

        ``noise`` (n + 1, B, horizon, 10), n = the sampler's steps, replaces the drawn noise: ``noise[0]``
        starts the chain, ``noise[i + 1]`` is step i's (used by DDPM only)."""
        cond = self.encode_obs(self.encoder_view(obs))
        B = obs["eef_pos"].shape[0]
        dtype, device = self.sqrt_abar.dtype, self.sqrt_abar.device
        n = self.config.inference_steps
        shape = (n + 1, B, self.config.horizon, ACTION_DIM)
        if noise is None:
            noise_device = generator.device if generator is not None else device
            # all noise at once: z[0] starts the chain, z[i + 1] is the noise of step i
            z = torch.randn(shape, generator=generator, device=noise_device, dtype=dtype).to(device)
        elif tuple(noise.shape) != shape:
            raise ValueError(
                f"noise: expected shape {shape} (sampler steps + 1, B, horizon, 10), got {tuple(noise.shape)}"
            )
        else:
            z = noise.to(device=device, dtype=dtype)
        if self.config.objective == "flow_matching":
            return self.integrate_flow(cond, z[0])
        timesteps, coeffs = self.sampling_tables(device, dtype)
        x = z[0]
        clip = self.config.clip_sample
        predicts_noise = self.config.prediction_type == "epsilon"
        for i in range(n):
            t = timesteps[i].expand(B)
            inv_sqrt_a, ratio, c_x0, c_x, c_eps, sigma = coeffs[i]
            out = self.denoise_with_cond(cond, x, t)
            if predicts_noise:
                eps, x0 = out, inv_sqrt_a * x - ratio * out
            else:
                x0, eps = out, (inv_sqrt_a * x - out) / ratio
            if clip:
                x0 = self.clip_prediction(x0)
            x = c_x0 * x0 + c_x * x + c_eps * eps + sigma * z[i + 1]
        return x

    def integrate_flow(self, cond: Any, x: torch.Tensor) -> torch.Tensor:
        """Starting noise x (B, horizon, 10) at t = 0 -> the chunk at t = 1: ``inference_steps`` steps
        h = 1/n of ``flow_integrator``, x <- x + h v(x, t_i) (Euler) or x <- x + h v(x + (h/2) v(x, t_i),
        t_i + h/2) (midpoint), t_i = i/n."""
        n = self.config.inference_steps
        h = 1.0 / n
        midpoint = self.config.flow_integrator == "midpoint"
        for i in range(n):
            v = self.velocity(cond, x, i / n)
            if midpoint:
                v = self.velocity(cond, x + (0.5 * h) * v, (i + 0.5) / n)
            x = x + h * v
        return x

    def velocity(self, cond: Any, x: torch.Tensor, t: float) -> torch.Tensor:
        """The flow's velocity v(x, t) (B, horizon, 10) at time t in [0, 1): the network at step K t; with
        ``clip_sample`` taken through the clipped clean-chunk estimate, (clip(x + (1 - t) v) - x) / (1 - t)."""
        v = self.denoise_with_cond(cond, x, x.new_full((x.shape[0],), self.config.num_train_timesteps * t))
        if self.config.clip_sample:
            v = (self.clip_prediction(x + (1 - t) * v) - x) / (1 - t)
        return v

    def clip_prediction(self, x0: torch.Tensor) -> torch.Tensor:
        """The ``clip_sample`` step on a predicted clean chunk (B, horizon, 10): a box clamp to
        [-1, 1] without symmetry, :func:`clip_action_norms` (which commutes with rotations) for a
        policy whose :meth:`symmetry_group` has more than the identity."""
        if self._has_symmetry:
            return clip_action_norms(x0)
        return x0.clamp(-1.0, 1.0)

    @functools.cached_property
    def _has_symmetry(self) -> bool:
        return self.symmetry_group().shape[0] > 1

    @torch.no_grad()
    def predict_action(
        self, obs: dict[str, torch.Tensor], generator: torch.Generator | None = None, noise: torch.Tensor | None = None
    ) -> torch.Tensor:
        """World-unit obs -> (B, n_action_steps, 10) world actions of steps t .. t + n_action_steps - 1.

        The 6-D rotation part is re-orthonormalised (Gram-Schmidt). ``generator`` makes the
        sampling deterministic (the noise is drawn on the generator's device); ``noise`` gives it
        explicitly (see :meth:`sample`).
        """
        obs = self.normalize_obs(obs)
        action = self.unnormalize_action(self.action_from_model(obs, self.sample(obs, generator, noise)))
        start = self.config.n_obs_steps - 1
        action = action[:, start : start + self.config.n_action_steps]
        rot6d = matrix_to_rot6d(rot6d_to_matrix(action[..., ROT6D]))
        return torch.cat([action[..., : ROT6D.start], rot6d, action[..., ROT6D.stop :]], dim=-1)

    def _check_action(self, action: torch.Tensor, what: str) -> torch.Tensor:
        shape = (self.config.horizon, ACTION_DIM)
        if action.ndim != 3 or tuple(action.shape[1:]) != shape:
            raise ValueError(f"{what}: expected shape (B, {shape[0]}, {shape[1]}), got {tuple(action.shape)}")
        return action
