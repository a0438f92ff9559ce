"""Typed training configs and the ``key=value`` overrides of ``isp train``.

A run is described by :class:`RunConfig`: the policy (name, preset, full policy config), the data
pipeline's :class:`~isp.data.config.DataConfig` and a :class:`TrainConfig` whose defaults are the
paper's (AdamW 1e-4, betas 0.95/0.999, weight decay 1e-6, cosine schedule with 500 warm-up steps,
batch 64, EMA power 0.75 / max decay 0.9999, 60000 / n_demos epochs, an evaluation every
1000 / n_demos epochs with 50 episodes).

Overrides are ``policy.KEY=value``, ``data.KEY=value``, ``train.KEY=value`` or a plain ``KEY=value``
that names exactly one field of the three; the data fields the policy decides (``horizon``,
``n_obs_steps``, ``n_action_steps``, ``workspace_center``) and the dataset path are not data keys.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from isp.data.config import DataConfig
from isp.data.source import stored_lerobot_mapping
from isp.errors import ConfigError
from isp.policies.base import policy_class
from isp.policies.config import (
    PolicyConfig,
    build_config,
    config_from_dict,
    field_types,
)

RUN_FORMAT = 1
SCOPES = ("policy", "data", "train")
#: DataConfig fields copied from the policy config (never set on their own).
DATA_FROM_POLICY = ("n_obs_steps", "horizon", "n_action_steps", "workspace_center")
#: DataConfig fields set by the command line (``--dataset``, ``--demos``) or by the TrainConfig
#: (the augmentation seed is ``train.seed``; :func:`isp.data.make_dataloader` sets it).
DATA_FROM_CLI = ("path", "n_demos", "seed")
#: DataConfig defaults of a training run: 2% of the demos (at least one) held out for the
#: validation loss, as in Diffusion Policy's configs, and the random z-rotation augmentation on,
#: as the paper trains every method (baselines included).
DATA_DEFAULTS: dict[str, Any] = {"val_fraction": 0.02, "rotation_augmentation": True}
#: TrainConfig fields that change how a run executes but not its results: they may differ
#: between a run and its resumption.
RUNTIME_KEYS = ("num_workers", "eval_workers", "time_limit_min", "wandb", "device", "progress")


@dataclass
class TrainConfig:
    """Optimisation, schedule, evaluation and logging of one training run.

    Attributes:
        seed: seeds torch, numpy and python, the data order and the augmentation.
        batch_size: GLOBAL batch; with W data-parallel processes each takes batch_size / W.
        lr, betas, weight_decay: AdamW.
        lr_scheduler: a diffusers ``get_scheduler`` name ("cosine", "linear", "constant_with_warmup", ...).
        lr_warmup_steps: linear warm-up steps of the schedule.
        epochs: passes over the training windows; None = max(1, round(60000 / n_demos)).
        max_steps: stop after this many optimiser steps (the schedule is sized to it); None = no cap.
        time_limit_min: stop (checkpoint, evaluate, report) once this session has trained this many
            minutes; the run is not finished and ``isp train --resume`` continues it, for as long again.
        ema: keep an exponential moving average of the weights (checkpoints and rollouts use it).
        ema_power, ema_max_decay: the EMA warm-up schedule (see :mod:`isp.policies.ema`).
        grad_clip: clip the gradient norm to this value; None = no clipping (as in the paper).
        num_workers: data-loader worker processes per training process (0 = load in the training
            process); None = min(4, usable cores - 1), so a small machine keeps a core for training
            (:func:`~isp.train.run_data.resolve_num_workers`).
        val_every: validation loss every this many epochs (0 = never).
        rollout_every: simulator evaluation every this many epochs; None = max(1, round(1000 /
            n_demos)) when an evaluation task is known, 0 = never.
        eval_task: simulator task of the rollouts; None = the dataset's task if the simulator knows it.
        n_eval_episodes: episodes per evaluation (fixed seeds eval_seed, eval_seed + 1, ...).
        eval_seed: first episode seed of every evaluation.
        eval_workers: simulator worker processes of an evaluation.
        eval_videos: episodes recorded as video per evaluation.
        eval_horizon: steps per evaluation episode; None = the task's horizon (MimicGen's).
        action_error_every: open-loop action error of the EMA policy (:mod:`isp.train.action_error`:
            position mm, rotation degrees, gripper sign accuracy on fixed validation and training
            windows) every this many epochs and at the end; None = the rollout period when the run
            has rollouts, ``val_every`` when it has none; 0 = never.
        action_error_windows: windows of each split (validation, training) the action error compares.
        checkpoint_every: write ``checkpoints/latest`` every this many epochs (and at the end).
        top_k: keep the k checkpoints with the highest success rate (``checkpoints/best-*``).
        log_every: optimiser steps between two training-loss entries in the logs.
        device: "auto" (CUDA when available), "cpu", "cuda" or "cuda:N".
        wandb: also log to Weights & Biases (needs the ``wandb`` package).
        progress: show the tqdm progress bar.
    """

    seed: int = 0
    batch_size: int = 64
    lr: float = 1e-4
    betas: tuple[float, float] = (0.95, 0.999)
    weight_decay: float = 1e-6
    lr_scheduler: str = "cosine"
    lr_warmup_steps: int = 500
    epochs: int | None = None
    max_steps: int | None = None
    time_limit_min: float | None = None
    ema: bool = True
    ema_power: float = 0.75
    ema_max_decay: float = 0.9999
    grad_clip: float | None = None
    num_workers: int | None = None
    val_every: int = 1
    rollout_every: int | None = None
    eval_task: str | None = None
    n_eval_episodes: int = 50
    eval_seed: int = 100_000
    eval_workers: int = 1
    eval_videos: int = 1
    eval_horizon: int | None = None
    action_error_every: int | None = None
    action_error_windows: int = 64
    checkpoint_every: int = 10
    top_k: int = 3
    log_every: int = 10
    device: str = "auto"
    wandb: bool = False
    progress: bool = True

    def __post_init__(self) -> None:
        positive = ("batch_size", "checkpoint_every", "log_every", "eval_workers", "action_error_windows")
        for name in positive:
            if getattr(self, name) < 1:
                raise ConfigError(f"train.{name} must be >= 1, got {getattr(self, name)}")
        non_negative = ("lr_warmup_steps", "num_workers", "val_every", "n_eval_episodes", "eval_videos", "top_k")
        for name in non_negative:
            if getattr(self, name) is not None and getattr(self, name) < 0:
                raise ConfigError(f"train.{name} must be >= 0, got {getattr(self, name)}")
        if self.eval_horizon is not None and self.eval_horizon < 1:
            raise ConfigError(f"train.eval_horizon must be >= 1 or None, got {self.eval_horizon}")
        for name in ("epochs", "max_steps", "rollout_every", "action_error_every"):
            value, least = getattr(self, name), 1 if name in ("epochs", "max_steps") else 0
            if value is not None and value < least:
                raise ConfigError(f"train.{name} must be >= {least} or None, got {value}")
        if not self.lr > 0:
            raise ConfigError(f"train.lr must be positive, got {self.lr}")
        if not (self.device in ("auto", "cpu", "cuda") or self.device.startswith("cuda:")):
            raise ConfigError(f"train.device must be auto, cpu, cuda or cuda:N, got {self.device!r}")
        if self.time_limit_min is not None and not self.time_limit_min > 0:
            raise ConfigError(f"train.time_limit_min must be positive or None, got {self.time_limit_min}")


@dataclass
class RunConfig:
    """Everything that determines a training run (saved as the run directory's ``config.json``)."""

    policy: str
    preset: str | None
    policy_config: PolicyConfig
    data: DataConfig
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": RUN_FORMAT,
            "policy": self.policy,
            "preset": self.preset,
            "policy_config": _jsonable(dataclasses.asdict(self.policy_config)),
            "data": _jsonable(dataclasses.asdict(self.data)),
            "train": _jsonable(dataclasses.asdict(self.train)),
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, payload: dict[str, Any], source: str = "config") -> RunConfig:
        try:
            if payload.get("format") != RUN_FORMAT:
                raise ConfigError(
                    f"{source}: run-config format {payload.get('format')!r}, this version reads {RUN_FORMAT}"
                )
            name = payload["policy"]
            policy_cfg = config_from_dict(policy_class(name).config_class, payload["policy_config"])
            data = config_from_dict(DataConfig, payload["data"])
            train = config_from_dict(TrainConfig, payload["train"])
        except KeyError as exc:
            raise ConfigError(f"{source}: missing key {exc.args[0]!r}") from None
        except ConfigError as exc:
            raise ConfigError(f"{source}: {exc}") from None
        return cls(policy=name, preset=payload.get("preset"), policy_config=policy_cfg, data=data, train=train)

    def differences(self, other: RunConfig, ignore_runtime: bool = True) -> list[str]:
        """``scope.key: a != b`` for every field that differs (runtime-only keys skipped)."""
        a, b = self.to_dict(), other.to_dict()
        out = []
        for key in ("policy", "preset"):
            if a[key] != b[key]:
                out.append(f"{key}: {a[key]!r} != {b[key]!r}")
        for scope, section in (("policy", "policy_config"), ("data", "data"), ("train", "train")):
            for key in sorted(set(a[section]) | set(b[section])):
                if ignore_runtime and scope == "train" and key in RUNTIME_KEYS:
                    continue
                if a[section].get(key) != b[section].get(key):
                    out.append(f"{scope}.{key}: {a[section].get(key)!r} != {b[section].get(key)!r}")
        return out


def _jsonable(value: Any) -> Any:
    """Tuples -> lists, paths -> str (what JSON keeps), recursively."""
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def override_keys(policy_config_class: type) -> dict[str, set[str]]:
    """The keys each scope accepts."""
    data_keys = set(field_types(DataConfig)) - set(DATA_FROM_POLICY) - set(DATA_FROM_CLI)
    return {"policy": set(field_types(policy_config_class)), "data": data_keys, "train": set(field_types(TrainConfig))}


def split_overrides(overrides: dict[str, str], policy_config_class: type) -> dict[str, dict[str, str]]:
    """Route ``{key: value}`` to the policy, data and train scopes; unknown/ambiguous keys raise."""
    keys = override_keys(policy_config_class)
    routed: dict[str, dict[str, str]] = {scope: {} for scope in SCOPES}
    for raw_key, value in overrides.items():
        scope, dot, key = raw_key.partition(".")
        if dot:
            if scope not in SCOPES:
                raise ConfigError(f"override {raw_key!r}: unknown scope {scope!r} (use policy., data. or train.)")
            if key not in keys[scope]:
                hint = ""
                if scope == "data" and key in DATA_FROM_POLICY:
                    hint = f" (the data pipeline takes {key!r} from the policy: use policy.{key})"
                elif scope == "data" and key in DATA_FROM_CLI:
                    hint = " (use --dataset / --demos / train.seed)"
                raise ConfigError(
                    f"unknown config key {raw_key!r}{hint}; known {scope} keys: {', '.join(sorted(keys[scope]))}"
                )
        else:
            key = raw_key
            owners = [s for s in SCOPES if key in keys[s]]
            if not owners:
                raise ConfigError(
                    f"unknown config key {key!r}: not a field of the {policy_config_class.__name__}, DataConfig or TrainConfig "
                    "(see config.json of a run for all keys; prefix with policy., data. or train.)"
                )
            if len(owners) > 1:
                raise ConfigError(
                    f"config key {key!r} is ambiguous: use one of {', '.join(f'{s}.{key}' for s in owners)}"
                )
            scope = owners[0]
        if key in routed[scope]:
            raise ConfigError(f"config key {scope}.{key} is given twice")
        routed[scope][key] = value
    return routed


def build_run_config(
    policy: str,
    dataset: str | Path,
    n_demos: int | None = None,
    preset: str | None = None,
    overrides: dict[str, Any] | None = None,
    train_defaults: dict[str, Any] | None = None,
) -> RunConfig:
    """Resolve a run from the command line's pieces (``train_defaults`` sit under the overrides)."""
    cls = policy_class(policy)
    routed = split_overrides(overrides or {}, cls.config_class)
    policy_cfg = build_config(cls.config_class, preset, **routed["policy"])
    data_values: dict[str, Any] = {k: getattr(policy_cfg, k) for k in DATA_FROM_POLICY}
    train = config_from_dict(TrainConfig, {**(train_defaults or {}), **routed["train"]})
    data_values.update(DATA_DEFAULTS)
    data_values.update(
        path=str(Path(dataset).expanduser().resolve()), n_demos=n_demos, seed=train.seed, **routed["data"]
    )
    if not any(key.startswith("lerobot_") for key in routed["data"]):
        data_values.update(stored_lerobot_mapping(dataset))
    data = config_from_dict(DataConfig, data_values)
    return RunConfig(policy=policy, preset=preset, policy_config=policy_cfg, data=data, train=train)


def resolve_epochs(train: TrainConfig, n_demos: int) -> int:
    """The paper's 60000 / n_demos unless ``train.epochs`` is set."""
    return train.epochs if train.epochs is not None else max(1, round(60000 / max(1, n_demos)))


def resolve_rollout_every(train: TrainConfig, n_demos: int) -> int:
    """The paper's 1000 / n_demos epochs unless ``train.rollout_every`` is set (0 = never)."""
    return train.rollout_every if train.rollout_every is not None else max(1, round(1000 / max(1, n_demos)))


def resolve_action_error_every(train: TrainConfig, rollout_every: int) -> int:
    """``train.action_error_every``, or when None the run's rollout period ``rollout_every`` (0: the
    run has no rollouts) and without rollouts ``train.val_every`` (0 = never)."""
    if train.action_error_every is not None:
        return train.action_error_every
    return rollout_every or train.val_every
