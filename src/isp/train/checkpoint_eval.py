"""Simulator evaluation of a checkpoint: a picklable agent factory and a JSON-ready summary.

:class:`CheckpointAgentFactory` is what :func:`isp.sim.evaluate.evaluate` calls once in every
worker process: it loads the checkpoint there (``isp.load_policy``) and wraps it in a
:class:`~isp.policies.agent.SeededAgent` (sampling noise seeded by each episode's seed, so a score
does not depend on how episodes are spread over workers), so no model crosses a process boundary.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from isp.data.camera import CameraPipeline
from isp.errors import CheckpointError, ConfigError
from isp.policies.agent import Agent, PolicyAgent, SeededAgent, takes_generator
from isp.policies.base import Policy, load_policy, read_checkpoint
from isp.policies.frame_rotation import FrameRotatedAgent, in_symmetry_group


@dataclass(frozen=True)
class CheckpointAgentFactory:
    """Zero-argument, picklable: ``factory()`` -> an :func:`episode_seeded_agent` of the checkpoint in
    ``checkpoint`` behind the camera pipeline stored with it.

    ``threads`` bounds torch's intra-op threads in the worker (several workers share the cores).
    ``frame_rotation`` (9 floats, a row-major rotation g) drives the agent in the world frame rotated
    by g about the policy's workspace centre (:class:`~isp.policies.frame_rotation.FrameRotatedAgent`).
    ``sampler`` ('ddim:16', 'euler:2', ...) replaces the sampler the checkpoint was saved with
    (:func:`set_sampler`).
    """

    checkpoint: str
    device: str = "cpu"
    expected_policy: str | None = None
    threads: int | None = None
    frame_rotation: tuple[float, ...] | None = None
    sampler: str | None = None

    def __call__(self) -> Agent:
        if self.threads is not None:
            torch.set_num_threads(self.threads)
        policy = load_policy(self.checkpoint, expected_policy=self.expected_policy, map_location=self.device)
        if self.sampler is not None:
            set_sampler(policy, self.sampler)
        agent = episode_seeded_agent(policy, self.device, checkpoint_camera(self.checkpoint))
        return in_rotated_frame(agent, self.frame_rotation)


@dataclass(frozen=True)
class LoadedAgentFactory:
    """``factory()`` -> an :func:`episode_seeded_agent` around a policy already in memory (in-process
    evaluation only: a training run evaluates its EMA weights without writing and re-reading them)."""

    policy: Policy
    device: str = "cpu"
    camera: CameraPipeline = CameraPipeline()
    frame_rotation: tuple[float, ...] | None = None

    def __call__(self) -> Agent:
        return in_rotated_frame(episode_seeded_agent(self.policy, self.device, self.camera), self.frame_rotation)


def parse_sampler(spec: str) -> tuple[str, int | None]:
    """'ddim:16' -> ("ddim", 16); 'euler' -> ("euler", None), the policy's default step count."""
    name, _, steps = spec.partition(":")
    if not name or (steps and not (steps.isdigit() and int(steps) >= 1)):
        raise ConfigError(f"sampler {spec!r}: expected NAME or NAME:STEPS with STEPS >= 1, e.g. 'ddim:16' or 'euler:2'")
    return name, int(steps) if steps else None


def set_sampler(policy: Policy, spec: str) -> None:
    """Sample ``policy`` with ``spec`` ('ddim:16', 'ddpm:100', 'euler:2', 'midpoint:4'): a diffusion
    policy takes ddim or ddpm, a flow-matching one euler or midpoint; anything else is a ConfigError."""
    name, steps = parse_sampler(spec)
    if not hasattr(policy, "set_sampler"):
        raise ConfigError(f"sampler {spec!r}: a {policy.name} policy has no sampler to choose (it acts in one pass)")
    policy.set_sampler(name, steps)


def episode_seeded_agent(policy: Policy, device: str, camera: CameraPipeline) -> PolicyAgent:
    """A :class:`~isp.policies.agent.SeededAgent` whose sampling noise the runner seeds with each
    episode's seed (``bind``), so an evaluation scores the same however its episodes are spread over
    workers; a plain PolicyAgent for a policy that cannot seed its sampling."""
    if takes_generator(policy):
        return SeededAgent(policy, device=device, camera=camera)
    return PolicyAgent(policy, device=device, camera=camera)


def in_rotated_frame(agent: PolicyAgent, frame_rotation: Sequence[float] | None) -> Agent:
    """``agent`` itself, or wrapped to see the world frame rotated by ``frame_rotation`` (9 floats)
    about its policy's workspace centre."""
    if frame_rotation is None:
        return agent
    g = np.asarray(frame_rotation, dtype=np.float64).reshape(3, 3)
    return FrameRotatedAgent(agent, g, agent.policy.normalizer.center)


def checkpoint_camera(checkpoint: str | os.PathLike) -> CameraPipeline:
    """The camera pipeline a checkpoint was trained with (``metadata["camera"]``; identity if absent)."""
    return CameraPipeline.from_metadata(read_checkpoint(checkpoint).get("metadata"), where=str(checkpoint))


def eval_env_kwargs(dataset_path: str | os.PathLike | None, task: str) -> dict[str, Any]:
    """``make_env`` keyword arguments for ``task``: the dataset's camera, image size and horizon when
    the dataset was recorded in that task (its ``env_args``), the simulator's defaults otherwise."""
    from isp.sim.env import env_kwargs_from_args

    if dataset_path is None or not Path(dataset_path).exists():
        return {}
    from isp.data.source import dataset_env_args

    env_args = dataset_env_args(dataset_path)
    if not env_args:
        return {}
    try:
        kwargs = env_kwargs_from_args(env_args)
    except (ConfigError, KeyError, TypeError, ValueError):  # env_args of another set-up: keep the defaults
        return {}
    if kwargs.get("task") != task:
        return {"image_size": kwargs["image_size"]} if "image_size" in kwargs else {}
    return {k: v for k, v in kwargs.items() if k != "task"}


def evaluate_agent(
    factory: Callable[[], Agent],
    policy_name: str,
    task: str,
    episodes: int,
    seed: int = 100_000,
    workers: int = 1,
    videos: int = 0,
    video_dir: str | os.PathLike | None = None,
    device: str = "cpu",
    env_kwargs: dict[str, Any] | None = None,
    echo: Callable[[str], None] = print,
    video_root: str | os.PathLike | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run ``episodes`` seeded episodes (seeds ``seed, seed + 1, ...``) of the agents ``factory`` builds.

    Returns ``{"eval/success_rate", "eval/mean_length", "eval/seconds", "task", "episodes", "seed",
    "horizon", "videos", "per_episode"}``; video paths are relative to ``video_root`` when given.
    """
    from isp.sim.evaluate import evaluate
    from isp.sim.tasks import task_spec

    echo(
        f"[eval] {policy_name} on {task!r}: {episodes} episodes (seeds {seed}..{seed + episodes - 1}), "
        f"{workers} worker(s) on {device}, {videos} video(s); starting the simulator ..."
    )
    start = time.perf_counter()
    result = evaluate(
        factory,
        task,
        list(range(seed, seed + episodes)),
        workers=workers,
        n_videos=videos,
        video_dir=video_dir,
        env_kwargs=env_kwargs,
        progress=progress,
    )
    lengths = [e.steps for e in result.episodes]
    root = Path(video_root) if video_root is not None else None
    video_paths = [str(Path(v).relative_to(root)) if root is not None else str(v) for v in result.videos]
    summary = {
        "eval/success_rate": float(result.success_rate),
        "eval/mean_length": float(sum(lengths) / len(lengths)) if lengths else None,
        "eval/seconds": time.perf_counter() - start,
        "task": task,
        "episodes": len(result.episodes),
        "seed": seed,
        "horizon": int((env_kwargs or {}).get("horizon") or task_spec(task).horizon),
        "videos": video_paths,
        "per_episode": [{"seed": e.seed, "success": e.success, "steps": e.steps} for e in result.episodes],
    }
    echo(
        f"[eval] success rate {100 * summary['eval/success_rate']:.1f}% over {summary['episodes']} episodes "
        f"in {summary['eval/seconds']:.0f} s"
    )
    return summary


def evaluate_checkpoint(
    checkpoint: str | os.PathLike,
    task: str,
    episodes: int,
    workers: int = 1,
    device: str = "cpu",
    expected_policy: str | None = None,
    frame_rotation: np.ndarray | None = None,
    sampler: str | None = None,
    **kwargs: Any,
) -> dict[str, Any]:
    """:func:`evaluate_agent` with the policy of ``checkpoint``: loaded here (a broken checkpoint fails
    in one line before any simulator starts) and used in-process, or re-loaded in every worker.

    ``frame_rotation`` (3, 3): run the episodes with the robot's world frame rotated by it (see
    :mod:`isp.policies.frame_rotation`); the summary then has ``frame_rotation`` (row-major) and
    ``frame_rotation_in_symmetry_group`` (whether the policy is equivariant to it, i.e. whether it
    scores as unrotated up to sampling noise). ``sampler`` ('ddim:16', 'euler:2', ...): sample with
    it instead of the checkpoint's own sampler; the summary then has ``sampler``."""
    checkpoint = Path(checkpoint)
    policy = load_policy(checkpoint, expected_policy=expected_policy, map_location=device)
    if sampler is not None:
        set_sampler(policy, sampler)  # a wrong name fails here, before any simulator starts
    name = policy.name
    rotation = None if frame_rotation is None else tuple(float(v) for v in np.asarray(frame_rotation).reshape(9))
    in_group = (
        None
        if frame_rotation is None
        else in_symmetry_group(np.asarray(frame_rotation), policy.symmetry_group().numpy())
    )
    if workers <= 1:
        factory: Callable[[], Agent] = LoadedAgentFactory(policy, device, checkpoint_camera(checkpoint), rotation)
    else:
        del policy
        threads = max(1, (os.cpu_count() or 1) // workers) if device == "cpu" else None  # workers share the cores
        factory = CheckpointAgentFactory(
            str(checkpoint),
            device=device,
            expected_policy=name,
            threads=threads,
            frame_rotation=rotation,
            sampler=sampler,
        )
    summary = evaluate_agent(factory, name, task, episodes, workers=workers, device=device, **kwargs)
    if sampler is not None:
        summary["sampler"] = sampler
    if rotation is not None:
        summary["frame_rotation"] = list(rotation)
        summary["frame_rotation_in_symmetry_group"] = in_group
    return summary


def write_results(path: Path, summary: dict[str, Any], checkpoint: Path) -> None:
    from isp.atomic import atomic_write_text

    if not checkpoint.is_dir():
        raise CheckpointError(f"{checkpoint}: not a checkpoint directory")
    payload = {"checkpoint": str(checkpoint), "metadata": read_checkpoint(checkpoint).get("metadata", {}), **summary}
    atomic_write_text(path, json.dumps(payload, indent=2))
