"""The training loop: set-up, the epochs of optimiser steps, and what follows each epoch.

One epoch is one pass over the training windows in an order drawn from (seed, epoch) alone.
At the end of an epoch come, in this order: validation loss (every ``val_every`` epochs), the
open-loop action error of the EMA policy (every ``action_error_every`` epochs), a simulator
evaluation of the EMA policy (every ``rollout_every`` epochs), the ``latest`` checkpoint (every
``checkpoint_every`` epochs and after every evaluation), the top-k copy, and the report. Checkpoints therefore sit on epoch boundaries, except the one written when a session
stops at ``train.time_limit_min`` (inside an epoch). A resumed run restores the weights, optimiser,
scheduler, EMA, RNG states (torch, numpy, python; of every process) and counters of its checkpoint
and continues exactly as the uninterrupted run would have (inside an epoch, by skipping the
batches already trained).

The pieces: :mod:`~isp.train.run_data` (datasets and loaders), :mod:`~isp.train.learner` (policy,
EMA, optimiser, schedule), :mod:`~isp.train.periodic_eval` (validation loss, action error and
rollouts, under saved-and-restored RNG states), :mod:`~isp.train.resume`
(``checkpoints/latest`` and resuming), :mod:`~isp.train.console` (messages and progress bar),
:mod:`~isp.train.metrics` and :mod:`~isp.train.report` (logs and ``report.md``).
"""

from __future__ import annotations

import itertools
import math
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from isp.atomic import atomic_write_text
from isp.errors import CheckpointError, ConfigError, ISPError
from isp.policies.base import Policy
from isp.train import distributed as dist_utils
from isp.train.checkpoint_dirs import LATEST, TopK
from isp.train.config import RunConfig
from isp.train.console import Console
from isp.train.learner import LossModule, build_learner, plan_steps, seed_everything
from isp.train.metrics import MetricsLogger
from isp.train.periodic_eval import TRAIN_WINDOWS, VAL_WINDOWS, PeriodicEval, due, plan_rollouts
from isp.train.report import format_duration, write_report
from isp.train.resume import Counters, restore_latest, save_latest
from isp.train.run_data import (
    dataset_env_name,
    load_run_data,
    make_eval_loader,
    make_train_loader,
    to_device,
)
from isp.train.rundir import CHECKPOINTS, CONFIG_FILE, check_new_run_dir, start_run_dir

__all__ = ["TrainResult", "Trainer", "train", "dataset_env_name", "make_eval_loader", "seed_everything"]


@dataclass
class TrainResult:
    run_dir: Path
    step: int
    epochs_done: int
    best_success: float | None
    checkpoint: Path
    wall_time_s: float


def train(
    config: RunConfig, run_dir: str | Path, resume: bool = False, echo: Callable[[str], None] = print
) -> TrainResult:
    """Train (or, with ``resume``, continue) the run ``config`` in ``run_dir``; see :class:`Trainer`."""
    return Trainer(config, Path(run_dir), resume=resume, echo=echo).run()


class Trainer:
    """Runs (or resumes) the training described by ``config`` in ``run_dir``.

    ``run_dir`` must already hold ``config.json`` (see :mod:`isp.train.rundir`); ``echo`` prints
    the set-up messages (rank 0 only).
    """

    def __init__(self, config: RunConfig, run_dir: Path, resume: bool = False, echo: Callable[[str], None] = print):
        self.config = config
        self.train_cfg = config.train
        self.run_dir = Path(run_dir)
        self.resume = resume
        self._echo = echo
        self.ckpt_root = self.run_dir / CHECKPOINTS
        self.step = 0
        self.epoch = 0  # completed epochs
        self.elapsed_before = 0.0  # wall time of earlier sessions of this run
        self.logger: MetricsLogger | None = None
        self.time_stopped = False  # this session stopped at train.time_limit_min (the run is not finished)
        self.last_success: float | None = None
        self.epoch_loss = math.nan

    @property
    def policy(self) -> Policy:
        """The trained policy (raw weights, not the EMA average)."""
        return self.learner.policy

    def elapsed(self) -> float:
        """Wall time of the run over all its sessions."""
        return self.elapsed_before + self.session_elapsed()

    def session_elapsed(self) -> float:
        """Wall time of this session (what ``train.time_limit_min`` limits)."""
        return time.perf_counter() - self._t0

    def _on_main(self, action: Callable[[], Any]) -> None:
        """Run ``action`` on rank 0; if it fails, every process fails (rank 0 with its message)."""
        error: BaseException | None = None
        if self.ctx.is_main:
            try:
                action()
            except ISPError as exc:
                error = exc
        if dist_utils.broadcast_flag(error is not None, self.ctx, self.device):
            raise error if error is not None else ConfigError("rank 0 refused the run (see its message)")

    def _metadata(self) -> dict[str, Any]:
        """What a checkpoint's config.json carries beside the policy."""
        return {
            "epoch": self.epoch,
            "step": self.step,
            "run": self.run_dir.name,
            "ema": self.learner.ema is not None,
            "dataset": str(self.config.data.path),
            "camera": self.config.data.camera.to_dict(),
            "env_name": self.rollouts.env_name,
            "task": self.rollouts.task or self.train_cfg.eval_task,
            "eval_env": self.rollouts.env,
        }

    def _counters(self) -> Counters:
        return Counters(self.step, self.epoch, self.elapsed())

    # ----- set-up and the loop --------------------------------------------------------------------
    def run(self) -> TrainResult:
        self._t0 = time.perf_counter()
        self.device = dist_utils.resolve_device(self.train_cfg.device, int(os.environ.get("LOCAL_RANK", "0")))
        self.ctx = dist_utils.setup(self.device)
        self.console = Console(self._echo, enabled=self.ctx.is_main)
        try:
            return self._run()
        finally:
            self.console.close_bar()
            if self.logger is not None:
                self.logger.close()
            dist_utils.cleanup(self.ctx)

    def _set_up(self) -> None:
        """Data, rollouts, loaders, policy and schedule (checked before anything is written), the run
        directory, and the state of a resumed run or the seeds of a new one."""
        tc, ctx, say = self.train_cfg, self.ctx, self.console.say
        if ctx.enabled:
            say(
                f"[train] data-parallel over {ctx.world_size} processes; global batch {tc.batch_size} = {ctx.world_size} x {tc.batch_size // ctx.world_size}"
            )
        per_rank = dist_utils.per_rank_batch(tc.batch_size, ctx)
        if not self.resume:
            self._on_main(lambda: check_new_run_dir(self.run_dir, self.config))
        self.data = load_run_data(self.config.data, ctx, say)
        self.rollouts = plan_rollouts(tc, self.config.data.path, self.data.n_demos, say)
        self.train_loader = make_train_loader(self.data.train, per_rank, tc, ctx, self.device)
        self.plan = plan_steps(tc, self.data.n_demos, len(self.train_loader))
        self.learner = build_learner(self.config, self.data, self.device, self.plan.total_steps)
        say(f"[train] policy {self.config.policy}: {self.learner.n_parameters:,} parameters on {self.device}")
        camera_hw = tuple(self.data.train.store.arrays["image"].shape[-2:])
        policy_hw = tuple(self.learner.policy.config.image_shape[-2:])
        if camera_hw != policy_hw:
            say(
                f"[train] the policy sees {policy_hw[0]}x{policy_hw[1]} crops of the {camera_hw[0]}x{camera_hw[1]} "
                "camera images: random crops in training, the centre crop in evaluation (policy.image_shape; "
                "data.camera_crop and data.camera_resize make the camera images)"
            )
        # nothing is written before the data, the task, the policy and the schedule have been checked
        if not self.resume:
            self._on_main(lambda: start_run_dir(self.run_dir, self.config))
        self.periodic = PeriodicEval(
            self.config, self.run_dir, self.learner, self.data, self.rollouts, per_rank, ctx, self.device, say
        )
        self.top_k = TopK(self.ckpt_root, tc.top_k)
        if self.resume:
            counters, self.top_k = restore_latest(
                self.run_dir, self.learner, self.config.policy, tc.top_k, tc.seed, ctx, self.device, say
            )
            self.step, self.epoch, self.elapsed_before = counters.step, counters.epoch, counters.elapsed_s
            # the runtime-only keys (workers, device, ...) may have changed
            self._on_main(lambda: atomic_write_text(self.run_dir / CONFIG_FILE, self.config.to_json()))
        else:
            seed_everything(tc.seed + 7919 * ctx.rank)
        if ctx.is_main:
            self.logger = MetricsLogger(
                self.run_dir,
                resume_step=self.step if self.resume else None,
                wandb=tc.wandb,
                run_name=self.run_dir.name,
                config=self.config.to_dict(),
            )
        self.report_info = {
            "n_parameters": self.learner.n_parameters,
            "epochs": self.plan.epochs,
            "world_size": ctx.world_size,
            "device": str(self.device),
            "dataset_sizes": f"{len(self.data.train)} / {self.data.n_val}",
        }

    def _run(self) -> TrainResult:
        self._set_up()
        tc, plan = self.train_cfg, self.plan
        module: nn.Module = LossModule(self.learner.policy)
        if self.ctx.enabled:
            module = nn.parallel.DistributedDataParallel(
                module, device_ids=[self.device.index] if self.device.type == "cuda" else None
            )
        self.console.say(
            f"[train] {plan.epochs} epochs x {plan.steps_per_epoch} steps"
            + (
                f", capped at train.max_steps = {plan.total_steps} steps "
                if plan.capped
                else f" = {plan.total_steps} steps "
            )
            + f"(batch {tc.batch_size}, lr {tc.lr:g}, {tc.lr_scheduler} with {tc.lr_warmup_steps} warm-up steps); "
            + (
                f"evaluation on {self.rollouts.task!r} every {self.rollouts.every} epochs ({tc.n_eval_episodes} episodes)"
                if self.rollouts.every
                else "no rollouts"
            )
            + (
                f"; action error every {self.periodic.action_error_every} epochs"
                if self.periodic.action_error_every
                else ""
            )
        )
        if self.step >= plan.total_steps:
            raise CheckpointError(f"{self.run_dir}: the run has already done its {plan.total_steps} steps")
        self.console.open_bar(plan.total_steps, self.step, show=tc.progress)
        stop = False
        while self.epoch < plan.epochs and not stop:
            epoch = self.epoch
            stop = self._train_epoch(module, epoch)
            partial = stop and self.step % plan.steps_per_epoch != 0  # stopped inside the epoch
            if not partial:
                self.epoch = epoch + 1
            final = stop or self.epoch >= plan.epochs
            self._end_of_epoch(epoch, final=final, partial=partial)
        self.console.close_bar()
        best = self.top_k.best
        self.console.say(
            f"[train] done: {self.step} steps in {format_duration(self.elapsed())}; run directory {self.run_dir}"
        )
        return TrainResult(
            self.run_dir,
            self.step,
            self.epoch,
            best.success if best else self.last_success,
            self.ckpt_root / LATEST,
            self.elapsed(),
        )

    def _train_epoch(self, module: nn.Module, epoch: int) -> bool:
        """One pass over the data; True when training must stop (step cap or time limit)."""
        tc, ctx, learner, console = self.train_cfg, self.ctx, self.learner, self.console
        total_steps = self.plan.total_steps
        batches = self._epoch_batches(epoch)
        learner.policy.train()
        running = torch.zeros((), dtype=torch.float64, device=self.device)
        epoch_sum = torch.zeros((), dtype=torch.float64, device=self.device)
        n_running = n_epoch = 0
        t_log = time.perf_counter()
        steps_at_log = self.step
        for batch in batches:
            batch = to_device(batch, self.device)
            loss = module(batch)
            learner.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if tc.grad_clip is not None:
                nn.utils.clip_grad_norm_(learner.policy.parameters(), tc.grad_clip)
            learner.optimizer.step()
            learner.scheduler.step()
            if learner.ema is not None:
                learner.ema.update(learner.policy)
            self.step += 1
            running += loss.detach()
            epoch_sum += loss.detach()
            n_running += 1
            n_epoch += 1
            console.step()
            if self.step % tc.log_every == 0:
                mean = float(running) / n_running  # the only host-device synchronisation of the loop
                if not math.isfinite(mean):
                    raise FloatingPointError(
                        f"training loss became {mean} between steps {steps_at_log} and {self.step} (epoch {epoch + 1})"
                    )
                now = time.perf_counter()
                rate = (self.step - steps_at_log) * tc.batch_size / max(now - t_log, 1e-9)
                lr = learner.scheduler.get_last_lr()[0]
                if tc.time_limit_min is not None:  # the bar's end (and ETA): the steps the time limit allows
                    left_s = max(60 * tc.time_limit_min - self.session_elapsed(), 0.0)
                    reachable = self.step + int(left_s * rate / tc.batch_size)
                    console.set_total(max(self.step, min(total_steps, reachable)))
                console.show(loss=f"{mean:.4f}", lr=f"{lr:.2e}", samples_s=f"{rate:.1f}", epoch=epoch + 1)
                if self.logger is not None:
                    self.logger.log(
                        "train", self.step, epoch, self.elapsed(), {"train/loss": mean, "lr": lr, "samples_per_s": rate}
                    )
                running.zero_()
                n_running, t_log, steps_at_log = 0, now, self.step
            stop = self.step >= total_steps
            if tc.time_limit_min is not None and not stop:
                stop = dist_utils.broadcast_flag(self.session_elapsed() >= 60 * tc.time_limit_min, ctx, self.device)
                if stop:
                    self.time_stopped = True
                    console.set_total(self.step)  # the bar ends where the session does
                    self.report_info["stopped"] = (
                        f"time limit of {tc.time_limit_min:g} min reached at step {self.step}; "
                        f"continue with `isp train --resume {self.run_dir}`"
                    )
                    console.say(f"[train] {self.report_info['stopped']}")
            if stop:
                break
        self.epoch_loss = float(epoch_sum) / max(n_epoch, 1)
        return stop or self.step >= total_steps

    def _epoch_batches(self, epoch: int) -> Iterable[Any]:
        """The batches of ``epoch`` still to train: all of them, or after a resume inside the epoch
        (a run stopped by its time limit) those the interrupted session had not reached."""
        steps_per_epoch = self.plan.steps_per_epoch
        done = self.step - epoch * steps_per_epoch
        if not 0 <= done < steps_per_epoch:
            raise CheckpointError(
                f"{self.run_dir}: step {self.step} is not inside epoch {epoch + 1} ({steps_per_epoch} steps each)"
            )
        self.train_loader.set_epoch(epoch)
        # the DistributedSampler cannot start mid-epoch: load and skip the batches already trained
        return itertools.islice(self.train_loader, done, None) if done else self.train_loader

    def _end_of_epoch(self, epoch: int, final: bool, partial: bool) -> None:
        """Validation, action error, rollouts, checkpoint, top-k and report after (part of) epoch ``epoch`` (0-based)."""
        tc = self.train_cfg
        done = epoch + 1
        train_loss = dist_utils.all_reduce_sum([self.epoch_loss], self.ctx, self.device)[0] / self.ctx.world_size
        val = self.periodic.validation_loss() if due(tc.val_every, done, final) else None
        record = {"train/loss": train_loss, "val/loss": val, "lr": self.learner.scheduler.get_last_lr()[0]}
        if partial:
            record["partial_epoch"] = True
        if self.logger is not None:
            self.logger.log("epoch", self.step, epoch, self.elapsed(), record)
        if due(self.periodic.action_error_every, done, final):
            self._log_action_error(epoch)
        rollout = due(self.rollouts.every, done, final)
        evaluated = self.periodic.run_rollouts(done, self._metadata()) if rollout else None
        admitted, dropped = None, []
        if evaluated is not None:
            self.last_success = evaluated["eval/success_rate"]
            if self.logger is not None:
                self.logger.log("eval", self.step, epoch, self.elapsed(), evaluated)
            admitted, dropped = self.top_k.admit(done, evaluated["eval/success_rate"])
        if rollout or final or done % tc.checkpoint_every == 0:
            path = save_latest(
                self.run_dir,
                self.learner,
                self._counters(),
                self.top_k,
                self._metadata(),
                self.ctx,
                finished=final and not self.time_stopped,
            )
            if self.ctx.is_main:
                self.top_k.materialize(admitted, dropped, path)
        if self.ctx.is_main and (rollout or final):
            status = "running" if not final else ("stopped at its time limit" if self.time_stopped else "finished")
            write_report(self.run_dir, status=status, extra={**self.report_info, "wall_time_s": self.elapsed()})

    def _log_action_error(self, epoch: int) -> None:
        """Measure the action error (rank 0), log it as an "action_error" record and pin it to the bar."""
        errors = self.periodic.action_errors()
        if errors is None:
            return
        if self.logger is not None:
            self.logger.log("action_error", self.step, epoch, self.elapsed(), errors)
        shown = VAL_WINDOWS if f"{VAL_WINDOWS}/pos_err_mm" in errors else TRAIN_WINDOWS
        self.console.pin(
            pos=f"{errors[f'{shown}/pos_err_mm']:.1f}mm",
            rot=f"{errors[f'{shown}/rot_err_deg']:.1f}°",
            grip=f"{errors[f'{shown}/gripper_acc']:.2f}",
        )
