"""Closed-loop evaluation: an agent on N seeded episodes of a task, in parallel worker processes.

The agent comes from ``agent_factory``, a picklable zero-argument callable (it is called once in
every worker, which is where a policy gets loaded): an object with the ``isp.policies.agent.Agent``
protocol, ``reset()`` per episode and ``act(frame) -> (k, 10)`` absolute actions, which are executed
in order before the agent is asked again; the frames in between go to the agent's optional
``observe(frame)``, so its observation history holds consecutive steps. An episode ends at success or at the task's horizon; its
score is the maximum reward (1 = success with the sparse rewards used here). This module never
imports a policy or torch model: the factory brings them.

Agents that need the simulator itself (the scripted expert reads object poses, a demo replay needs
the episode's seed) may define ``bind(env, seed)``; the runner calls it before ``reset()``.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from isp.sim.parallel import ordered_map

VIDEO_FPS = 20
VIDEO_SCALE = 4  # 84 px -> 336 px (a multiple of 16, as video encoders want)
SCENE_SIZE = 336  # the third-person view beside the wrist view in videos (SimEnv.scene_image)

_WORKER: dict[str, Any] = {}


@dataclass
class EpisodeResult:
    seed: int
    success: bool
    max_reward: float
    steps: int
    video: str | None = None


@dataclass
class EvalResult:
    task: str
    success_rate: float
    episodes: list[EpisodeResult]
    videos: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def mean_max_reward(self) -> float:
        return float(np.mean([e.max_reward for e in self.episodes])) if self.episodes else 0.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "n_episodes": len(self.episodes),
            "success_rate": self.success_rate,
            "mean_max_reward": self.mean_max_reward,
            "seconds": self.seconds,
            "videos": list(self.videos),
            "episodes": [asdict(e) for e in self.episodes],
        }

    def to_json(self, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent)


def _init_worker(agent_factory: Callable[[], Any], env_kwargs: dict[str, Any], video_dir: str | None) -> None:
    from isp.sim.env import make_env

    _WORKER["env"] = make_env(**env_kwargs)
    _WORKER["agent"] = agent_factory()
    _WORKER["video_dir"] = video_dir


def _run_episode(job: tuple[int, bool]) -> EpisodeResult:
    seed, record = job
    return run_episode(_WORKER["env"], _WORKER["agent"], seed, video_dir=_WORKER["video_dir"] if record else None)


def run_episode(env, agent, seed: int, video_dir: str | os.PathLike | None = None) -> EpisodeResult:
    """One seeded episode of ``agent`` in ``env`` (a :class:`isp.sim.env.SimEnv`)."""
    frame = env.reset(seed=seed)
    if hasattr(agent, "bind"):
        agent.bind(env, seed)
    agent.reset()
    scene = video_dir is not None and getattr(env, "scene_size", 0) > 0
    frames = [video_frame(frame["image"], env.scene_image() if scene else None)] if video_dir is not None else None
    max_reward, steps, success = 0.0, 0, False
    while steps < env.horizon and not success:
        chunk = np.asarray(agent.act(frame), dtype=np.float64)
        if chunk.ndim == 1:
            chunk = chunk[None]
        if chunk.ndim != 2 or chunk.shape[1] != 10 or chunk.shape[0] < 1:
            raise ValueError(f"agent.act returned shape {chunk.shape}; expected (k, 10) absolute actions")
        observe = getattr(agent, "observe", None)
        for index, action in enumerate(chunk):
            frame, reward, done, info = env.step(action)
            steps += 1
            max_reward = max(max_reward, reward)
            success = info["success"]
            if frames is not None:
                frames.append(video_frame(frame["image"], env.scene_image() if scene else None))
            if done or success or steps >= env.horizon:
                break
            if observe is not None and index < len(chunk) - 1:
                observe(frame)  # intermediate frames keep the agent's history at consecutive steps
    video = None
    if frames is not None:
        video = str(Path(video_dir) / f"{env.task}_seed{seed}.mp4")
        write_video(video, frames)
    return EpisodeResult(seed=int(seed), success=bool(success), max_reward=float(max_reward), steps=steps, video=video)


def video_frame(wrist: np.ndarray, scene: np.ndarray | None = None) -> np.ndarray:
    """One video frame: the wrist image (H, W, 3) uint8 with each pixel enlarged VIDEO_SCALE times,
    and the scene view to its right when given (the shorter of the two padded black at the bottom)."""
    wrist = np.repeat(np.repeat(wrist, VIDEO_SCALE, 0), VIDEO_SCALE, 1)
    if scene is None:
        return wrist
    height = max(wrist.shape[0], scene.shape[0])
    pad = [np.pad(image, ((0, height - image.shape[0]), (0, 0), (0, 0))) for image in (wrist, scene)]
    return np.concatenate(pad, axis=1)


def write_video(path: str | os.PathLike, frames: Sequence[np.ndarray], fps: int = VIDEO_FPS) -> None:
    """Frames (H, W, 3) uint8 (of :func:`video_frame`) -> mp4 (H.264)."""
    import imageio.v2 as imageio

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with imageio.get_writer(path, fps=fps, codec="libx264", quality=7, macro_block_size=1) as writer:
        for image in frames:
            writer.append_data(image)


def evaluate(
    agent_factory: Callable[[], Any],
    task: str,
    seeds: Sequence[int] | int,
    workers: int = 1,
    n_videos: int = 0,
    video_dir: str | os.PathLike | None = None,
    env_kwargs: dict[str, Any] | None = None,
    progress: bool = True,
) -> EvalResult:
    """Success rate of the agent over seeded episodes (an int ``seeds`` means ``range(seeds)``).

    The first ``n_videos`` episodes are recorded as mp4 in ``video_dir``: the eye-in-hand view the
    agent sees and, beside it, the table from a scene camera (rendered for video episodes only).
    ``env_kwargs`` go to :func:`isp.sim.env.make_env` (e.g. ``image_size``, ``horizon``).
    With ``workers=1`` everything runs in this process (the factory is called here).
    """
    from isp.sim.tasks import task_spec

    task_spec(task)  # a clear error before any worker starts
    seeds = list(range(seeds)) if isinstance(seeds, int) else [int(s) for s in seeds]
    if n_videos and video_dir is None:
        raise ValueError("n_videos > 0 needs a video_dir")
    kwargs = dict(env_kwargs or {})
    kwargs["task"] = task
    if n_videos and kwargs.get("render", True):
        kwargs.setdefault("scene_size", SCENE_SIZE)  # videos show the table beside the wrist view
    jobs = [(s, i < n_videos) for i, s in enumerate(seeds)]
    start = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc=f"evaluate {task}", unit="ep", dynamic_ncols=True)
    episodes: list[EpisodeResult] = []
    results = ordered_map(
        _init_worker,
        (agent_factory, kwargs, None if video_dir is None else str(video_dir)),
        _run_episode,
        jobs,
        workers=min(workers, len(jobs)),
    )
    try:
        for _, episode in results:
            episodes.append(episode)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(success=f"{np.mean([e.success for e in episodes]):.2f}")
    finally:
        results.close()
        if bar is not None:
            bar.close()
        if "env" in _WORKER and workers <= 1:  # in-process run: free the simulator and GL context
            _WORKER.pop("env").close()
            _WORKER.clear()
    return EvalResult(
        task=task,
        success_rate=float(np.mean([e.success for e in episodes])) if episodes else 0.0,
        episodes=episodes,
        videos=[e.video for e in episodes if e.video],
        seconds=time.perf_counter() - start,
    )
