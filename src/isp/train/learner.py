"""What the optimiser trains: the policy, its EMA, AdamW and the learning-rate schedule, and the
number of steps they are sized to."""

from __future__ import annotations

import random
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn

from isp.errors import ConfigError
from isp.policies.base import Policy, policy_class
from isp.policies.ema import EMA
from isp.train.config import RunConfig, TrainConfig, resolve_epochs

if TYPE_CHECKING:
    from isp.train.run_data import RunData


def seed_everything(seed: int) -> None:
    """Seed torch, numpy and python's global generators."""
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


@dataclass(frozen=True)
class StepPlan:
    """How long the run trains: ``epochs`` passes of ``steps_per_epoch`` optimiser steps, capped at
    ``total_steps`` (``train.max_steps``)."""

    epochs: int
    steps_per_epoch: int
    total_steps: int

    @property
    def capped(self) -> bool:
        return self.total_steps < self.epochs * self.steps_per_epoch


def plan_steps(train: TrainConfig, n_demos: int, steps_per_epoch: int) -> StepPlan:
    """The paper's epoch count for ``n_demos`` demos (unless ``train.epochs`` is set), capped by ``train.max_steps``."""
    epochs = resolve_epochs(train, n_demos)
    total = epochs * steps_per_epoch
    if train.max_steps is not None:
        total = min(total, train.max_steps)
    return StepPlan(epochs, steps_per_epoch, total)


@dataclass
class Learner:
    """The trained policy (raw weights), its EMA copy (None when ``train.ema`` is off), the optimiser
    and the learning-rate scheduler: what a step updates and a checkpoint saves."""

    policy: Policy
    ema: EMA | None
    optimizer: torch.optim.Optimizer
    scheduler: Any  # a torch LR scheduler from diffusers' get_scheduler

    @property
    def deploy_policy(self) -> Policy:
        """The policy that checkpoints and evaluations use: the EMA average when EMA is on."""
        return self.ema.module if self.ema is not None else self.policy

    @property
    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.policy.parameters())

    def state_dict(self) -> dict[str, Any]:
        return {
            "model": self.policy.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "ema": self.ema.state_dict() if self.ema is not None else None,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Inverse of :meth:`state_dict`; KeyError, RuntimeError or ValueError when ``state`` does not fit."""
        self.policy.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        if self.ema is not None:
            self.ema.load_state_dict(state["ema"])


def make_optimizer(
    params: Iterable[nn.Parameter], lr: float, betas: tuple[float, float], weight_decay: float
) -> torch.optim.AdamW:
    """AdamW with the multi-tensor (foreach) update: one kernel per update term for all parameters
    instead of one per parameter, the same arithmetic (bit-identical weights on the CPU; 3 ms less a
    step for the 130 tensors of a ``cpu`` preset on 2 cores)."""
    return torch.optim.AdamW(params, lr=lr, betas=betas, weight_decay=weight_decay, foreach=True)


def build_learner(config: RunConfig, data: RunData, device: torch.device, total_steps: int) -> Learner:
    """The policy of ``config`` with the same initial weights on every process (seeded by
    ``train.seed``), fitted to ``data``'s normaliser, and its EMA, AdamW and schedule.

    ConfigError when the dataset's windows do not fit the policy (e.g. images smaller than
    ``image_shape``) or the scheduler name is unknown.
    """
    from diffusers.optimization import get_scheduler

    tc = config.train
    cls = policy_class(config.policy)
    seed_everything(tc.seed)
    policy = cls(config.policy_config)
    policy.set_normalizer(data.normalizer)
    policy.to(device)
    ema = EMA(policy, power=tc.ema_power, max_decay=tc.ema_max_decay) if tc.ema else None
    optimizer = make_optimizer(policy.parameters(), tc.lr, tuple(tc.betas), tc.weight_decay)
    _check_sample(policy, data, config)
    try:
        scheduler = get_scheduler(
            tc.lr_scheduler, optimizer=optimizer, num_warmup_steps=tc.lr_warmup_steps, num_training_steps=total_steps
        )
    except (ValueError, KeyError) as exc:
        raise ConfigError(f"train.lr_scheduler {tc.lr_scheduler!r}: {exc}") from None
    return Learner(policy, ema, optimizer, scheduler)


def _check_sample(policy: Policy, data: RunData, config: RunConfig) -> None:
    """The dataset's first window must fit the policy: one ConfigError line, before training."""
    from torch.utils.data import default_collate

    sample = default_collate([data.train[0]])
    try:
        policy.check_obs(sample["obs"])
    except ValueError as exc:
        raise ConfigError(f"{config.data.path} does not fit policy {config.policy!r}: {exc}") from None


class LossModule(nn.Module):
    """``forward(batch) = policy.compute_loss(batch)``: what DDP wraps, so its gradient hooks fire."""

    def __init__(self, policy: Policy):
        super().__init__()
        self.policy = policy

    def forward(self, batch: dict[str, Any]) -> torch.Tensor:
        return self.policy.compute_loss(batch)
