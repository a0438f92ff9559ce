"""What the trainer measures between epochs: the validation loss, the open-loop action error and
simulator rollouts.

All run under saved-and-restored global RNG states (:func:`isp.train.state.preserved_rng`), so
they never change the training's random stream: a run with them and a run without end with the
same weights. The validation loss is averaged over all processes; the action error and the
rollouts run on rank 0 while the others wait. The action error samples with a generator seeded
by ``train.seed`` on fixed windows, so equal weights give equal figures (a resumed run logs what
the uninterrupted one logged).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch.utils.data import DataLoader

from isp.errors import ConfigError
from isp.train import distributed as dist_utils
from isp.train.action_error import action_error, fixed_windows
from isp.train.config import RunConfig, TrainConfig, resolve_action_error_every, resolve_rollout_every
from isp.train.learner import Learner, seed_everything
from isp.train.run_data import RunData, dataset_env_name, make_val_loader, to_device
from isp.train.rundir import CHECKPOINTS
from isp.train.state import preserved_rng

if TYPE_CHECKING:
    from isp.data import SequenceDataset

#: the record prefixes of the action error's window sets
VAL_WINDOWS, TRAIN_WINDOWS = "val", "train_windows"

#: where the EMA weights are written for rollouts in several worker processes
EVAL_SNAPSHOT = ".eval-policy"


def due(every: int, done: int, final: bool) -> bool:
    """Whether a measurement taken every ``every`` epochs (0 = never) is due after ``done`` epochs;
    a run's last epoch (``final``) always gets one."""
    return bool(every) and (done % every == 0 or final)


@dataclass(frozen=True)
class Rollouts:
    """The simulator evaluations of a run: ``task`` (None: no rollouts) every ``every`` epochs, in an
    environment made with ``env`` (``make_env`` keyword arguments); ``env_name`` is the dataset's."""

    task: str | None
    env_name: str | None
    env: dict[str, Any]
    every: int


def plan_rollouts(
    train: TrainConfig, data_path: str | os.PathLike, n_demos: int, say: Callable[[str], None]
) -> Rollouts:
    """The rollouts of a run: ``train.eval_task`` (checked even when rollouts are off) or the task of
    the dataset's environment, with the dataset's camera and image size when it was recorded there."""
    from isp.train.checkpoint_eval import eval_env_kwargs

    env_name = dataset_env_name(data_path)
    task = _rollout_task(train, env_name, say)
    env: dict[str, Any] = {}
    if task is not None:
        env = eval_env_kwargs(data_path, task)
        if train.eval_horizon is not None:
            env["horizon"] = train.eval_horizon
    return Rollouts(task, env_name, env, resolve_rollout_every(train, n_demos) if task else 0)


def _rollout_task(train: TrainConfig, env_name: str | None, say: Callable[[str], None]) -> str | None:
    if train.eval_task is not None:
        from isp.sim.tasks import task_spec

        task = task_spec(train.eval_task).name
    elif train.rollout_every == 0 or train.n_eval_episodes == 0:
        return None
    elif env_name is None:
        say("[train] the dataset names no environment (no env_args): rollouts off (set train.eval_task)")
        return None
    else:
        from isp.sim.tasks import task_for_env_name

        try:
            task = task_for_env_name(env_name).name
        except ConfigError:
            if train.rollout_every:
                raise
            say(
                f"[train] no simulator task for the dataset's environment {env_name!r}: rollouts off (set train.eval_task)"
            )
            return None
    return None if train.rollout_every == 0 or train.n_eval_episodes == 0 else task


class PeriodicEval:
    """Measures ``learner``'s policies on ``data``: the raw weights' validation loss (each process
    its share of the validation windows, in batches of ``batch``), and the deploy policy's action
    error (every ``action_error_every`` epochs) and ``rollouts``."""

    def __init__(
        self,
        config: RunConfig,
        run_dir: Path,
        learner: Learner,
        data: RunData,
        rollouts: Rollouts,
        batch: int,
        ctx: dist_utils.DistContext,
        device: torch.device,
        say: Callable[[str], None],
    ):
        self.config = config
        self.run_dir = run_dir
        self.learner = learner
        self.rollouts = rollouts
        self.batch = batch
        self.ctx = ctx
        self.device = device
        self.say = say
        self.val_loader: DataLoader | None = make_val_loader(data.val, batch, config.train, ctx)
        self.action_error_every = resolve_action_error_every(config.train, rollouts.every)
        self._error_windows: list[tuple[str, SequenceDataset, np.ndarray]] = []
        if ctx.is_main and self.action_error_every:
            n = config.train.action_error_windows
            splits = ([(VAL_WINDOWS, data.val)] if data.n_val else []) + [(TRAIN_WINDOWS, data.unaugmented_train())]
            self._error_windows = [(prefix, dataset, fixed_windows(len(dataset), n)) for prefix, dataset in splits]

    @torch.no_grad()
    def validation_loss(self) -> float | None:
        """Mean loss over the validation windows of all processes (eval mode, noise seeded by
        (seed, rank)); None without a validation set."""
        if self.val_loader is None:
            return None
        policy = self.learner.policy
        total = count = 0.0
        with preserved_rng():
            seed_everything(self.config.train.seed + 104_729 * (self.ctx.rank + 1))
            policy.eval()
            try:
                for batch in self.val_loader:
                    batch = to_device(batch, self.device)
                    n = batch["action"].shape[0]
                    total += float(policy.compute_loss(batch)) * n
                    count += n
            finally:
                policy.train()
        total, count = dist_utils.all_reduce_sum([total, count], self.ctx, self.device)
        return total / count if count else None

    def action_errors(self) -> dict[str, Any] | None:
        """The deploy policy's open-loop action error on the fixed validation and training windows,
        on rank 0: ``{"val/pos_err_mm", ..., "train_windows/gripper_acc", "windows": {prefix: count}}``
        (no ``val/`` keys without validation windows); None on the others, which wait."""
        record: dict[str, Any] | None = None
        if self.ctx.is_main:
            record, counts = {}, {}
            with preserved_rng():
                for prefix, dataset, indices in self._error_windows:
                    error = action_error(
                        self.learner.deploy_policy, dataset, indices, seed=self.config.train.seed, batch_size=self.batch
                    )
                    if error is not None:
                        record.update(error.as_record(prefix))
                        counts[prefix] = error.n_windows
            record["windows"] = counts
        dist_utils.barrier(self.ctx)
        return record

    def run_rollouts(self, epoch_label: int, metadata: dict[str, Any]) -> dict[str, Any] | None:
        """Rollouts of the deploy policy after epoch ``epoch_label`` (1-based) on rank 0 (its
        :func:`~isp.train.checkpoint_eval.evaluate_agent` summary); None on the others, which wait."""
        result = None
        if self.ctx.is_main:
            from isp.train.checkpoint_eval import (
                LoadedAgentFactory,
                evaluate_agent,
                evaluate_checkpoint,
            )

            tc = self.config.train
            common: dict[str, Any] = {
                "task": self.rollouts.task,
                "episodes": tc.n_eval_episodes,
                "seed": tc.eval_seed,
                "workers": tc.eval_workers,
                "videos": tc.eval_videos,
                "video_dir": self.run_dir / "videos" / f"epoch{epoch_label:05d}",
                "device": str(self.device),
                "env_kwargs": self.rollouts.env,
                "echo": self.say,
                "video_root": self.run_dir,
                "progress": False,
            }
            deploy = self.learner.deploy_policy
            with preserved_rng():
                try:
                    if tc.eval_workers > 1:  # the workers load the EMA weights from a snapshot
                        snapshot = self.run_dir / CHECKPOINTS / EVAL_SNAPSHOT
                        deploy.save_pretrained(snapshot, metadata=metadata)
                        result = evaluate_checkpoint(snapshot, **common)
                    else:
                        factory = LoadedAgentFactory(deploy, str(self.device), self.config.data.camera)
                        result = evaluate_agent(factory, self.config.policy, **common)
                finally:
                    self.learner.policy.train()
        dist_utils.barrier(self.ctx)
        return result
