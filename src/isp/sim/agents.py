"""Agents that need no policy (the scripted expert, an open-loop demo replay, holding still) and a
wrapper that records what another agent executes.

They follow the ``isp.policies.agent.Agent`` protocol (``reset()``, ``act(frame) -> (k, 10)``) and
use the runner's optional ``bind(env, seed)`` hook. Their classes are picklable factories for
:func:`isp.sim.evaluate.evaluate` (``agent_factory=ExpertAgent``).
"""

from __future__ import annotations

import os

import h5py
import numpy as np

from isp.errors import DatasetError


class ExpertAgent:
    """The task's scripted expert, one action per call (it reads the simulator's object poses)."""

    def __init__(self) -> None:
        self.expert = None

    def bind(self, env, seed: int) -> None:
        from isp.sim.experts import make_expert

        if self.expert is None or self.expert.env is not env:
            self.expert = make_expert(env)

    def reset(self) -> None:
        self.expert.reset()

    def act(self, frame: dict[str, np.ndarray]) -> np.ndarray:
        return self.expert.act(frame)[None]


class HoldAgent:
    """Holds the pose it starts in with the gripper open: a baseline that should never succeed."""

    def __init__(self, chunk: int = 8) -> None:
        self.chunk = chunk
        self.hold: np.ndarray | None = None

    def bind(self, env, seed: int) -> None:
        self.hold = env.current_action(gripper=-1.0)

    def reset(self) -> None:
        pass

    def act(self, frame: dict[str, np.ndarray]) -> np.ndarray:
        return np.repeat(self.hold[None], self.chunk, 0)


class ReplayAgent:
    """Replays the 10-D actions of the demo recorded from the episode's seed, open loop, in chunks."""

    def __init__(self, path: str | os.PathLike, chunk: int = 8) -> None:
        self.path = str(path)
        self.chunk = chunk
        self.actions: dict[int, np.ndarray] = {}
        with h5py.File(self.path, "r") as f:
            for demo in f["data"].values():
                self.actions[int(demo.attrs["seed"])] = np.array(demo["actions_10d"])
        self._current: np.ndarray | None = None
        self._t = 0

    def bind(self, env, seed: int) -> None:
        if seed not in self.actions:
            raise DatasetError(f"{self.path}: no demo recorded from seed {seed} (seeds: {sorted(self.actions)})")
        self._current = self.actions[seed]

    def reset(self) -> None:
        self._t = 0

    def act(self, frame: dict[str, np.ndarray]) -> np.ndarray:
        t = min(self._t, len(self._current) - 1)
        chunk = self._current[t : t + self.chunk]
        if len(chunk) < self.chunk:  # past the end: hold the last action
            chunk = np.concatenate([chunk, np.repeat(self._current[-1:], self.chunk - len(chunk), 0)])
        self._t += self.chunk
        return chunk


class ActionRecorder:
    """Passes ``agent`` through (``reset``, ``observe``, ``act``) and keeps every action chunk it hands
    to the simulator in ``chunks``, to compare two closed loops step by step."""

    def __init__(self, agent) -> None:
        self.agent, self.chunks = agent, []

    def reset(self) -> None:
        self.agent.reset()

    def observe(self, frame: dict[str, np.ndarray]) -> None:
        self.agent.observe(frame)

    def act(self, frame: dict[str, np.ndarray]) -> np.ndarray:
        chunk = np.asarray(self.agent.act(frame))
        self.chunks.append(chunk)
        return chunk
