"""The training loop: data, policy, AdamW + schedule, EMA, validation, rollouts, checkpoints, logs.

One epoch is one pass over the training windows in an order drawn from (seed, epoch) alone.
At the end of an epoch come, in this order: validation loss (every ``val_every`` epochs), a
simulator evaluation of the EMA policy (every ``rollout_every`` epochs), the ``latest``
checkpoint (every ``checkpoint_every`` epochs and after every evaluation), the top-k copy, and
the report. Checkpoints therefore sit on epoch boundaries, except the one written when a session
stops at ``train.time_limit_min`` (inside an epoch). A resumed run restores the weights, optimiser,
scheduler, EMA, RNG states (torch, numpy, python; of every process) and counters of its checkpoint
and continues exactly as the uninterrupted run would have (inside an epoch, by skipping the
batches already trained).
Validation and evaluation run under saved-and-restored RNG states, so they never change the
training's random stream.
"""

from __future__ import annotations

import itertools
import math
import os
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset, DistributedSampler

from isp.atomic import atomic_write_text
from isp.errors import CheckpointError, ConfigError, ISPError
from isp.policies.base import Policy, policy_class, read_checkpoint
from isp.policies.ema import EMA
from isp.train import distributed as dist_utils
from isp.train.checkpoints import LATEST, TopK, write_checkpoint
from isp.train.config import RunConfig, resolve_epochs, resolve_rollout_every
from isp.train.metrics import MetricsLogger, truncate_metrics
from isp.train.report import format_duration, write_report
from isp.train.rundir import (
    CHECKPOINTS,
    CONFIG_FILE,
    check_new_run_dir,
    latest_checkpoint,
    start_run_dir,
)
from isp.train.state import load_state, rng_state, set_rng_state

EVAL_SNAPSHOT = ".eval-policy"


@dataclass
class TrainResult:
    run_dir: Path
    step: int
    epochs_done: int
    best_success: float | None
    checkpoint: Path
    wall_time_s: float


class LossModule(nn.Module):
    """``forward(batch) = policy.compute_loss(batch)``: what DDP wraps, so its gradient hooks fire."""

    def __init__(self, policy: Policy):
        super().__init__()
        self.policy = policy

    def forward(self, batch: dict[str, Any]) -> torch.Tensor:
        return self.policy.compute_loss(batch)


def to_device(batch: Any, device: torch.device) -> Any:
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, dict):
        return {k: to_device(v, device) for k, v in batch.items()}
    return batch


def seed_everything(seed: int) -> None:
    import random

    import numpy as np

    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def train(config: RunConfig, run_dir: str | Path, resume: bool = False, echo: Callable[[str], None] = print) -> TrainResult:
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
        self._bar = None

    # ----- messages ----------------------------------------------------------------------------
    def say(self, message: str) -> None:
        if not self.ctx.is_main:
            return
        if self._bar is not None:
            self._bar.write(message)
        else:
            self._echo(message)

    def elapsed(self) -> float:
        """Wall time of the run over all its sessions."""
        return self.elapsed_before + self.session_elapsed()

    def session_elapsed(self) -> float:
        """Wall time of this session (what ``train.time_limit_min`` limits)."""
        return time.perf_counter() - self._t0

    # ----- set-up ------------------------------------------------------------------------------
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

    def _build_data(self) -> None:
        from isp.data import build_datasets

        t = time.perf_counter()
        self.say(f"[train] loading dataset {self.config.data.path} (decoding images; large files take a while) ...")
        # rank 0 first, so that a dataset cache is written once and then read by the others
        if self.ctx.is_main:
            self.train_ds, self.val_ds, self.normalizer = build_datasets(self.config.data)
        dist_utils.barrier(self.ctx)
        if not self.ctx.is_main:
            self.train_ds, self.val_ds, self.normalizer = build_datasets(self.config.data)
        if len(self.train_ds) == 0:
            raise ConfigError(f"{self.config.data.path}: no training windows (demos too short for horizon {self.config.data.horizon}?)")
        self.n_demos = len(self.train_ds.episodes) + (len(self.val_ds.episodes) if self.val_ds is not None else 0)
        n_val = len(self.val_ds) if self.val_ds is not None else 0
        self.say(
            f"[train] dataset ready in {time.perf_counter() - t:.1f} s: {len(self.train_ds)} training windows from "
            f"{self.n_demos} demos, {n_val} validation windows; normaliser centre {tuple(round(c, 3) for c in self.normalizer.center)}, "
            f"scale {self.normalizer.scale:.4f} m"
        )
        convention, why = self.train_ds.store.image_convention
        self.say(f"[train] images stored {'upright' if convention == 'opencv' else 'upside down (flipped upright)'}: {why}")

    def _loader(self, dataset: Dataset, batch: int) -> DataLoader:
        """Batches that depend on (seed, epoch) only (``loader.set_epoch``), split over processes.

        Each process takes every W-th index of one shared per-epoch permutation, so a global
        batch holds the same windows, with the same augmentation (drawn from (seed, epoch, index)),
        whatever the number of processes.
        """
        from isp.data import make_dataloader

        ctx = self.ctx
        sampler = DistributedSampler(dataset, num_replicas=ctx.world_size, rank=ctx.rank, shuffle=True, seed=self.train_cfg.seed)
        return make_dataloader(
            dataset, batch_size=batch, sampler=sampler, num_workers=self.train_cfg.num_workers,
            seed=self.train_cfg.seed, pin_memory=self.device.type == "cuda",
        )

    def _build_model(self) -> None:
        cls = policy_class(self.config.policy)
        seed_everything(self.train_cfg.seed)  # identical initial weights on every process
        self.policy = cls(self.config.policy_config)
        self.policy.set_normalizer(self.normalizer)
        self.policy.to(self.device)
        tc = self.train_cfg
        self.ema = EMA(self.policy, power=tc.ema_power, max_decay=tc.ema_max_decay) if tc.ema else None
        self.optimizer = torch.optim.AdamW(self.policy.parameters(), lr=tc.lr, betas=tuple(tc.betas), weight_decay=tc.weight_decay)
        self._check_sample()
        self.n_parameters = count_parameters(self.policy)
        self.say(f"[train] policy {self.config.policy}: {self.n_parameters:,} parameters on {self.device}")

    def _check_sample(self) -> None:
        """The dataset's windows must fit the policy (e.g. images at least ``image_shape``): one line, before training."""
        from torch.utils.data import default_collate

        sample = default_collate([self.train_ds[0]])
        try:
            self.policy.check_obs(sample["obs"])
        except ValueError as exc:
            raise ConfigError(f"{self.config.data.path} does not fit policy {self.config.policy!r}: {exc}") from None

    def _build_schedule(self) -> None:
        from diffusers.optimization import get_scheduler

        tc = self.train_cfg
        self.epochs = resolve_epochs(tc, self.n_demos)
        self.steps_per_epoch = len(self.train_loader)
        self.total_steps = self.epochs * self.steps_per_epoch
        if tc.max_steps is not None:
            self.total_steps = min(self.total_steps, tc.max_steps)
        try:
            self.scheduler = get_scheduler(
                tc.lr_scheduler, optimizer=self.optimizer, num_warmup_steps=tc.lr_warmup_steps, num_training_steps=self.total_steps
            )
        except (ValueError, KeyError) as exc:
            raise ConfigError(f"train.lr_scheduler {tc.lr_scheduler!r}: {exc}") from None
        self.rollout_every = resolve_rollout_every(tc, self.n_demos) if self.eval_task else 0

    def _resolve_eval_task(self) -> str | None:
        """The simulator task of the rollouts: ``train.eval_task`` (checked even when rollouts are
        off) or the task of the dataset's environment; None when there are no rollouts."""
        tc = self.train_cfg
        self.env_name = dataset_env_name(self.config.data.path)
        if tc.eval_task is not None:
            from isp.sim.tasks import task_spec

            task = task_spec(tc.eval_task).name
        elif tc.rollout_every == 0 or tc.n_eval_episodes == 0:
            return None
        elif self.env_name is None:
            self.say("[train] the dataset names no environment (no env_args): rollouts off (set train.eval_task)")
            return None
        else:
            from isp.sim.tasks import task_for_env_name

            try:
                task = task_for_env_name(self.env_name).name
            except ConfigError:
                if tc.rollout_every:
                    raise
                self.say(f"[train] no simulator task for the dataset's environment {self.env_name!r}: rollouts off (set train.eval_task)")
                return None
        return None if tc.rollout_every == 0 or tc.n_eval_episodes == 0 else task

    def _restore(self) -> None:
        ckpt = latest_checkpoint(self.run_dir)
        self.say(f"[train] resuming from {ckpt} ...")
        held = read_checkpoint(ckpt)["policy"]
        if held != self.config.policy:
            raise CheckpointError(f"{ckpt}: holds a {held!r} policy but the run trains {self.config.policy!r}")
        state = load_state(ckpt, map_location=self.device)
        if state.get("finished"):
            raise CheckpointError(f"{self.run_dir}: the run has finished ({state['epoch']} epochs, {state['step']} steps); nothing to resume")
        try:
            self.policy.load_state_dict(state["model"])
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])
            if self.ema is not None:
                self.ema.load_state_dict(state["ema"])
        except (KeyError, RuntimeError, ValueError) as exc:
            raise CheckpointError(f"{ckpt}: training state does not fit this run ({type(exc).__name__}: {str(exc).splitlines()[0]})") from None
        self.step, self.epoch = int(state["step"]), int(state["epoch"])
        self.elapsed_before = float(state["elapsed_s"])
        self.top_k = TopK(self.ckpt_root, self.train_cfg.top_k, state["top_k"])
        self.top_k.entries = [e for e in self.top_k.entries if (self.ckpt_root / e.name).is_dir()]
        self.top_k.prune()
        rngs = state["rng"]
        if len(rngs) != self.ctx.world_size:
            self.say(
                f"[train] the run was trained with {len(rngs)} processes and resumes with {self.ctx.world_size}: "
                "the data split changes, so results will not match an uninterrupted run bit for bit"
            )
        if self.ctx.rank < len(rngs):
            set_rng_state(rngs[self.ctx.rank])
        else:
            seed_everything(self.train_cfg.seed + 7919 * self.ctx.rank + self.epoch)
        if self.ctx.is_main:
            truncate_metrics(self.run_dir, self.step, self.epoch)
        self.say(f"[train] resumed at epoch {self.epoch}, step {self.step}")

    # ----- training state -------------------------------------------------------------------------
    def _gather_rng(self) -> list[dict[str, Any]]:
        """RNG states of every process (rank order); only rank 0's list is complete."""
        mine = rng_state()
        if not self.ctx.enabled:
            return [mine]
        import torch.distributed as dist

        gathered: list[Any] = [None] * self.ctx.world_size
        dist.all_gather_object(gathered, _rng_to_lists(mine))
        return [_rng_from_lists(g) for g in gathered]

    def _training_state(self, rngs: list[dict[str, Any]], finished: bool) -> dict[str, Any]:
        return {
            "model": self.policy.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "ema": self.ema.state_dict() if self.ema is not None else None,
            "rng": rngs,
            "step": self.step,
            "epoch": self.epoch,
            "elapsed_s": self.elapsed(),
            "top_k": self.top_k.to_list(),
            "world_size": self.ctx.world_size,
            "finished": finished,
        }

    def deploy_policy(self) -> Policy:
        """The policy that checkpoints and rollouts use: the EMA average when EMA is on."""
        return self.ema.module if self.ema is not None else self.policy

    def _metadata(self) -> dict[str, Any]:
        return {"epoch": self.epoch, "step": self.step, "run": self.run_dir.name, "ema": self.ema is not None,
                "dataset": str(self.config.data.path), "camera": self.config.data.camera.to_dict(), "env_name": self.env_name, "task": self.eval_task or self.train_cfg.eval_task, "eval_env": self.eval_env}

    def _check_replicas(self) -> None:
        """Data-parallel processes must hold the same weights; a divergence is a bug, never saved."""
        if not self.ctx.enabled:
            return
        import torch.distributed as dist

        flat = torch.cat([p.detach().double().flatten() for p in self.policy.parameters()])
        mine = torch.stack([flat.sum(), flat.square().sum(), (flat * torch.arange(len(flat), device=flat.device)).sum()])
        gathered = [torch.empty_like(mine) for _ in range(self.ctx.world_size)]
        dist.all_gather(gathered, mine)
        if any(not torch.equal(g, gathered[0]) for g in gathered):
            raise RuntimeError(f"data-parallel replicas diverged at step {self.step}: weight checksums {[g.tolist() for g in gathered]}")

    def _save_latest(self, finished: bool = False) -> Path:
        self._check_replicas()
        rngs = self._gather_rng()
        path = self.ckpt_root / LATEST
        if self.ctx.is_main:
            write_checkpoint(path, self.deploy_policy(), self._training_state(rngs, finished), self._metadata())
        dist_utils.barrier(self.ctx)
        return path

    # ----- validation and rollouts ----------------------------------------------------------------
    @torch.no_grad()
    def validate(self) -> float | None:
        """Mean loss over the validation windows (eval mode, fixed noise); None without a validation set."""
        if self.val_loader is None:
            return None
        saved = rng_state()
        seed_everything(self.train_cfg.seed + 104_729 * (self.ctx.rank + 1))
        self.policy.eval()
        total = count = 0.0
        try:
            for batch in self.val_loader:
                batch = to_device(batch, self.device)
                n = batch["action"].shape[0]
                total += float(self.policy.compute_loss(batch)) * n
                count += n
        finally:
            self.policy.train()
            set_rng_state(saved)
        total, count = dist_utils.all_reduce_sum([total, count], self.ctx, self.device)
        return total / count if count else None

    def _evaluate(self, epoch_label: int) -> dict[str, Any] | None:
        """Rollouts of the EMA policy in the simulator (rank 0) after epoch ``epoch_label`` (1-based); the others wait."""
        result = None
        if self.ctx.is_main:
            from isp.train.evaluation import (
                LoadedAgentFactory,
                evaluate_agent,
                evaluate_checkpoint,
            )

            tc = self.train_cfg
            common: dict[str, Any] = {
                "task": self.eval_task, "episodes": tc.n_eval_episodes, "seed": tc.eval_seed, "workers": tc.eval_workers,
                "videos": tc.eval_videos, "video_dir": self.run_dir / "videos" / f"epoch{epoch_label:05d}",
                "device": str(self.device), "env_kwargs": self.eval_env, "echo": self.say, "video_root": self.run_dir,
                "progress": False,
            }
            saved = rng_state()
            try:
                if tc.eval_workers > 1:  # the workers load the EMA weights from a snapshot
                    snapshot = self.ckpt_root / EVAL_SNAPSHOT
                    self.deploy_policy().save_pretrained(snapshot, metadata=self._metadata())
                    result = evaluate_checkpoint(snapshot, **common)
                else:
                    factory = LoadedAgentFactory(self.deploy_policy(), str(self.device), self.config.data.camera)
                    result = evaluate_agent(factory, self.config.policy, **common)
            finally:
                self.policy.train()
                set_rng_state(saved)
        dist_utils.barrier(self.ctx)
        return result

    # ----- the loop -------------------------------------------------------------------------------
    def run(self) -> TrainResult:
        self._t0 = time.perf_counter()
        self.device = dist_utils.resolve_device(self.train_cfg.device, int(os.environ.get("LOCAL_RANK", "0")))
        self.ctx = dist_utils.setup(self.device)
        try:
            return self._run()
        finally:
            if self._bar is not None:
                self._bar.close()
            if self.logger is not None:
                self.logger.close()
            dist_utils.cleanup(self.ctx)

    def _run(self) -> TrainResult:
        tc, ctx = self.train_cfg, self.ctx
        if ctx.enabled:
            self.say(f"[train] data-parallel over {ctx.world_size} processes; global batch {tc.batch_size} = {ctx.world_size} x {tc.batch_size // ctx.world_size}")
        per_rank = dist_utils.per_rank_batch(tc.batch_size, ctx)
        if not self.resume:
            self._on_main(lambda: check_new_run_dir(self.run_dir, self.config))
        self._build_data()
        self.eval_task = self._resolve_eval_task()
        self.eval_env: dict[str, Any] = {}
        if self.eval_task is not None:
            from isp.train.evaluation import eval_env_kwargs

            self.eval_env = eval_env_kwargs(self.config.data.path, self.eval_task)
            if self.train_cfg.eval_horizon is not None:
                self.eval_env["horizon"] = self.train_cfg.eval_horizon
        self._build_model()
        # nothing is written before the data, the task and the policy have been checked
        if not self.resume:
            self._on_main(lambda: start_run_dir(self.run_dir, self.config))
        self.train_loader = self._loader(self.train_ds, per_rank)
        self.val_loader = None
        if self.val_ds is not None and len(self.val_ds) > 0 and tc.val_every > 0:
            val_subset = torch.utils.data.Subset(self.val_ds, range(ctx.rank, len(self.val_ds), ctx.world_size))
            self.val_loader = make_eval_loader(val_subset, per_rank, tc.num_workers, tc.seed)
        self._build_schedule()
        self.top_k = TopK(self.ckpt_root, tc.top_k)
        if self.resume:
            self._restore()
            # the runtime-only keys (workers, device, ...) may have changed
            self._on_main(lambda: atomic_write_text(self.run_dir / CONFIG_FILE, self.config.to_json()))
        else:
            seed_everything(tc.seed + 7919 * ctx.rank)
        if ctx.is_main:
            self.logger = MetricsLogger(self.run_dir, resume_step=self.step if self.resume else None, wandb=tc.wandb,
                                        run_name=self.run_dir.name, config=self.config.to_dict())
        self.report_info = {"n_parameters": self.n_parameters, "epochs": self.epochs, "world_size": ctx.world_size,
                            "device": str(self.device), "dataset_sizes": f"{len(self.train_ds)} / {len(self.val_ds) if self.val_ds is not None else 0}"}
        module: nn.Module = LossModule(self.policy)
        if ctx.enabled:
            module = nn.parallel.DistributedDataParallel(module, device_ids=[self.device.index] if self.device.type == "cuda" else None)
        self.say(
            f"[train] {self.epochs} epochs x {self.steps_per_epoch} steps"
            + (f", capped at train.max_steps = {self.total_steps} steps " if self.total_steps < self.epochs * self.steps_per_epoch else f" = {self.total_steps} steps ")
            + 
            f"(batch {tc.batch_size}, lr {tc.lr:g}, {tc.lr_scheduler} with {tc.lr_warmup_steps} warm-up steps); "
            + (f"evaluation on {self.eval_task!r} every {self.rollout_every} epochs ({tc.n_eval_episodes} episodes)" if self.rollout_every else "no rollouts")
        )
        if self.step >= self.total_steps:
            raise CheckpointError(f"{self.run_dir}: the run has already done its {self.total_steps} steps")
        from tqdm.auto import tqdm

        self._bar = tqdm(total=self.total_steps, initial=self.step, unit="step", dynamic_ncols=True, desc="train",
                         disable=not (ctx.is_main and tc.progress), mininterval=1.0 if sys.stderr.isatty() else 30.0)
        stop = False
        while self.epoch < self.epochs and not stop:
            epoch = self.epoch
            stop = self._train_epoch(module, epoch)
            partial = stop and self.step % self.steps_per_epoch != 0  # stopped inside the epoch
            if not partial:
                self.epoch = epoch + 1
            final = stop or self.epoch >= self.epochs
            self._end_of_epoch(epoch, final=final, partial=partial)
        self._bar.close()
        self._bar = None
        best = self.top_k.best
        if ctx.is_main:
            self.say(f"[train] done: {self.step} steps in {format_duration(self.elapsed())}; run directory {self.run_dir}")
        return TrainResult(self.run_dir, self.step, self.epoch, best.success if best else self._last_success,
                           self.ckpt_root / LATEST, self.elapsed())

    def _train_epoch(self, module: nn.Module, epoch: int) -> bool:
        """One pass over the data; True when training must stop (step cap or time limit)."""
        tc, ctx = self.train_cfg, self.ctx
        batches = self._epoch_batches(epoch)
        self.policy.train()
        running = torch.zeros((), dtype=torch.float64, device=self.device)
        epoch_sum = torch.zeros((), dtype=torch.float64, device=self.device)
        n_running = n_epoch = 0
        t_log = time.perf_counter()
        steps_at_log = self.step
        for batch in batches:
            batch = to_device(batch, self.device)
            loss = module(batch)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if tc.grad_clip is not None:
                nn.utils.clip_grad_norm_(self.policy.parameters(), tc.grad_clip)
            self.optimizer.step()
            self.scheduler.step()
            if self.ema is not None:
                self.ema.update(self.policy)
            self.step += 1
            running += loss.detach()
            epoch_sum += loss.detach()
            n_running += 1
            n_epoch += 1
            self._bar.update(1)
            if self.step % tc.log_every == 0:
                mean = float(running) / n_running  # the only host-device synchronisation of the loop
                if not math.isfinite(mean):
                    raise FloatingPointError(f"training loss became {mean} between steps {steps_at_log} and {self.step} (epoch {epoch + 1})")
                now = time.perf_counter()
                rate = (self.step - steps_at_log) * tc.batch_size / max(now - t_log, 1e-9)
                lr = self.scheduler.get_last_lr()[0]
                if tc.time_limit_min is not None:  # the bar's end (and ETA): the steps the time limit allows
                    left_s = max(60 * tc.time_limit_min - self.session_elapsed(), 0.0)
                    reachable = self.step + int(left_s * rate / tc.batch_size)
                    self._bar.total = max(self.step, min(self.total_steps, reachable))
                self._bar.set_postfix(loss=f"{mean:.4f}", lr=f"{lr:.2e}", samples_s=f"{rate:.1f}", epoch=epoch + 1, refresh=False)
                if self.logger is not None:
                    self.logger.log("train", self.step, epoch, self.elapsed(), {"train/loss": mean, "lr": lr, "samples_per_s": rate})
                running.zero_()
                n_running, t_log, steps_at_log = 0, now, self.step
            stop = self.step >= self.total_steps
            if tc.time_limit_min is not None and not stop:
                stop = dist_utils.broadcast_flag(self.session_elapsed() >= 60 * tc.time_limit_min, ctx, self.device)
                if stop:
                    self._time_stopped = True
                    self._bar.total = self.step  # the bar ends where the session does
                    self.report_info["stopped"] = (
                        f"time limit of {tc.time_limit_min:g} min reached at step {self.step}; "
                        f"continue with `isp train --resume {self.run_dir}`"
                    )
                    self.say(f"[train] {self.report_info['stopped']}")
            if stop:
                break
        self._epoch_loss = float(epoch_sum) / max(n_epoch, 1)
        return stop or self.step >= self.total_steps

    def _epoch_batches(self, epoch: int) -> Iterable[Any]:
        """The batches of ``epoch`` still to train: all of them, or after a resume inside the epoch
        (a run stopped by its time limit) those the interrupted session had not reached."""
        done = self.step - epoch * self.steps_per_epoch
        if not 0 <= done < self.steps_per_epoch:
            raise CheckpointError(f"{self.run_dir}: step {self.step} is not inside epoch {epoch + 1} ({self.steps_per_epoch} steps each)")
        self.train_loader.set_epoch(epoch)
        # the DistributedSampler cannot start mid-epoch: load and skip the batches already trained
        return itertools.islice(self.train_loader, done, None) if done else self.train_loader

    _time_stopped = False  # this session stopped at train.time_limit_min (the run is not finished)

    def _end_of_epoch(self, epoch: int, final: bool, partial: bool) -> None:
        tc = self.train_cfg
        done = epoch + 1
        train_loss = dist_utils.all_reduce_sum([self._epoch_loss], self.ctx, self.device)[0] / self.ctx.world_size
        val = self.validate() if (tc.val_every and (done % tc.val_every == 0 or final)) else None
        record = {"train/loss": train_loss, "val/loss": val, "lr": self.scheduler.get_last_lr()[0]}
        if partial:
            record["partial_epoch"] = True
        if self.logger is not None:
            self.logger.log("epoch", self.step, epoch, self.elapsed(), record)
        rollout = bool(self.rollout_every) and (done % self.rollout_every == 0 or final)
        evaluated = self._evaluate(done) if rollout else None
        admitted, dropped = None, []
        if evaluated is not None:
            self._last_success = evaluated["eval/success_rate"]
            if self.logger is not None:
                self.logger.log("eval", self.step, epoch, self.elapsed(), evaluated)
            admitted, dropped = self.top_k.admit(done, evaluated["eval/success_rate"])
        if rollout or final or done % tc.checkpoint_every == 0:
            path = self._save_latest(finished=final and not self._time_stopped)
            if self.ctx.is_main:
                self.top_k.materialize(admitted, dropped, path)
        if self.ctx.is_main and (rollout or final):
            status = "running" if not final else ("stopped at its time limit" if self._time_stopped else "finished")
            write_report(self.run_dir, status=status,
                         extra={**self.report_info, "wall_time_s": self.elapsed()})

    _last_success: float | None = None
    _epoch_loss: float = math.nan


def dataset_env_name(path: str | os.PathLike) -> str | None:
    """``env_name`` of the dataset's robomimic ``env_args`` (None when the file has none)."""
    from isp.data.reader import open_hdf5, read_env_args

    with open_hdf5(path) as f:
        env_args = read_env_args(f, str(path))
    return None if env_args is None else env_args.get("env_name")


def make_eval_loader(dataset: Dataset, batch: int, num_workers: int, seed: int) -> DataLoader:
    """Fixed-order loader of the validation windows."""
    from isp.data import make_dataloader

    return make_dataloader(dataset, batch_size=batch, shuffle=False, num_workers=num_workers, seed=seed)


def _rng_to_lists(state: dict[str, Any]) -> dict[str, Any]:
    """RNG states with tensors/arrays as lists (for all_gather_object between processes)."""
    out = {
        "torch": state["torch"].tolist(),
        "numpy": {**state["numpy"], "keys": state["numpy"]["keys"].tolist()},
        "python": state["python"],
    }
    if "cuda" in state:
        out["cuda"] = [s.tolist() for s in state["cuda"]]
    return out


def _rng_from_lists(state: dict[str, Any]) -> dict[str, Any]:
    out = {
        "torch": torch.tensor(state["torch"], dtype=torch.uint8),
        "numpy": {**state["numpy"], "keys": torch.tensor(state["numpy"]["keys"], dtype=torch.int64)},
        "python": state["python"],
    }
    if "cuda" in state:
        out["cuda"] = [torch.tensor(s, dtype=torch.uint8) for s in state["cuda"]]
    return out
