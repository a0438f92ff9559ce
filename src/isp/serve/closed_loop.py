"""The closed loop over the network in simulation, compared with the in-process evaluation runner.

The simulator plays the robot: :func:`isp.sim.evaluate.evaluate` drives a :class:`RemoteAgent`
whose every action chunk comes from a policy server (loaded from the checkpoint, camera pipeline
included), and, separately, an in-process :class:`SeededAgent` on the same checkpoint and seeds.
Both seed their sampling with the episode seed, so a correct deployment path gives the same
actions, hence the same episodes: per-episode success, max reward and length are compared, and
(with ``workers=1``) a digest of every action chunk. Both sides compute with the same number of torch
threads (a different count splits reductions differently): this process's, or with worker processes,
``cpu_count // workers`` in each worker and on the server.
"""

from __future__ import annotations

import functools
import hashlib
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from isp.policies.agent import SeededAgent
from isp.policies.base import load_policy
from isp.serve.remote_agent import RemoteAgent
from isp.serve.server import ServerThread, load_camera, server_from_checkpoint


class LocalAgent(SeededAgent):
    """The in-process reference: the checkpoint's policy behind its own camera pipeline, as on the server;
    ``threads`` sets torch's thread count (a worker process starts with torch's default)."""

    def __init__(self, checkpoint: str, device: str = "cpu", threads: int | None = None):
        if threads is not None:
            torch.set_num_threads(threads)
        super().__init__(load_policy(checkpoint, map_location=device), device, camera=load_camera(checkpoint))


class ChunkRecorder:
    """Wraps an agent factory; every agent it makes records a SHA-256 of each action chunk per episode
    (kept here when the runner calls the factory in this process, i.e. ``workers=1``)."""

    def __init__(self, factory: Callable[[], Any]):
        self.factory = factory
        self.digests: dict[int, list[str]] = {}
        self.agents: list[Any] = []

    def __call__(self) -> _Recording:
        self.agents.append(self.factory())
        return _Recording(self.agents[-1], self.digests)

    def close(self) -> None:
        for agent in self.agents:
            if hasattr(agent, "close"):
                agent.close()
        self.agents.clear()


class _Recording:
    def __init__(self, agent: Any, digests: dict[int, list[str]]):
        self.agent, self.digests, self.seed = agent, digests, -1

    def bind(self, env: Any, seed: int) -> None:
        self.seed = int(seed)
        self.digests[self.seed] = []
        self.agent.bind(env, seed)

    def reset(self) -> None:
        self.agent.reset()

    def observe(self, frame: dict[str, np.ndarray]) -> None:
        self.agent.observe(frame)

    def act(self, frame: dict[str, np.ndarray]) -> np.ndarray:
        chunk = np.ascontiguousarray(self.agent.act(frame), dtype=np.float32)
        self.digests[self.seed].append(hashlib.sha256(chunk.tobytes()).hexdigest()[:16])
        return chunk


@dataclass
class ClosedLoopComparison:
    task: str
    local: Any  # isp.sim.evaluate.EvalResult
    remote: Any
    local_chunks: dict[int, list[str]] = field(default_factory=dict)
    remote_chunks: dict[int, list[str]] = field(default_factory=dict)

    @property
    def episodes_match(self) -> bool:
        key = lambda e: (e.seed, e.success, e.max_reward, e.steps)  # noqa: E731
        return [key(e) for e in self.local.episodes] == [key(e) for e in self.remote.episodes]

    @property
    def chunks_match(self) -> bool | None:
        if not self.local_chunks or not self.remote_chunks:
            return None  # not recorded (worker processes)
        return self.local_chunks == self.remote_chunks

    def summary(self) -> str:
        n_chunks = sum(len(v) for v in self.local_chunks.values())
        lines = [
            f"closed loop on {self.task}, {len(self.local.episodes)} episodes:",
            f"  in-process success rate {self.local.success_rate:.3f} ({self.local.seconds:.1f} s), "
            f"over the network {self.remote.success_rate:.3f} ({self.remote.seconds:.1f} s)",
            f"  per-episode (seed, success, max reward, steps) identical: {self.episodes_match}",
            f"  action chunks identical: {self.chunks_match} ({n_chunks} chunks compared)",
        ]
        for a, b in zip(self.local.episodes, self.remote.episodes):
            lines.append(
                f"    seed {a.seed}: in-process {a.success!s:5} {a.max_reward:.2f} {a.steps:4d} steps | network {b.success!s:5} {b.max_reward:.2f} {b.steps:4d} steps"
            )
        return "\n".join(lines)


def compare_closed_loop(
    checkpoint: str | os.PathLike,
    task: str,
    seeds: Sequence[int] | int,
    workers: int = 1,
    env_kwargs: dict[str, Any] | None = None,
    device: str = "cpu",
) -> ClosedLoopComparison:
    """Evaluate ``checkpoint`` on ``task`` in-process and through a loopback server, same seeds."""
    from isp.sim.evaluate import evaluate

    checkpoint = str(checkpoint)
    threads = None if workers <= 1 else max(1, (os.cpu_count() or 1) // workers)  # workers share the cores
    local_factory = ChunkRecorder(functools.partial(LocalAgent, checkpoint, device, threads))
    local = evaluate(
        local_factory if workers <= 1 else local_factory.factory,
        task,
        seeds,
        workers=workers,
        env_kwargs=env_kwargs,
        progress=False,
    )
    with ServerThread(server_from_checkpoint(checkpoint, device=device, num_threads=threads)) as server:
        remote_factory = ChunkRecorder(functools.partial(RemoteAgent, server.url))
        try:
            remote = evaluate(
                remote_factory if workers <= 1 else remote_factory.factory,
                task,
                seeds,
                workers=workers,
                env_kwargs=env_kwargs,
                progress=False,
            )
        finally:
            remote_factory.close()
    return ClosedLoopComparison(task, local, remote, local_factory.digests, remote_factory.digests)
