"""The evaluation runner's ``Agent`` protocol over the network: the simulator plays the robot and
every action chunk comes from a policy server, exactly as a real robot would get it."""

from __future__ import annotations

import numpy as np

from isp.serve.client import PolicyClient


class RemoteAgent:
    """``reset()`` / ``act(frame) -> (n_action_steps, 10)`` backed by a :class:`PolicyClient`.

    The evaluation runner's ``bind(env, seed)`` hook gives the episode seed, with which the server
    session's sampling is seeded at ``reset()``; the episode can then be compared action for
    action with an in-process :class:`~isp.policies.agent.SeededAgent` bound to the same seed.
    Picklable as a factory: ``functools.partial(RemoteAgent, url)``.
    """

    def __init__(self, url: str, token: str | None = None, timeout: float = 60.0):
        self.client = PolicyClient(url, token=token, timeout=timeout)
        self.episode_seed: int | None = None

    def bind(self, env: object, seed: int) -> None:
        self.episode_seed = int(seed)

    def reset(self, seed: int | None = None) -> None:
        self.client.reset(self.episode_seed if seed is None else seed)

    def observe(self, frame: dict[str, np.ndarray]) -> None:
        """Append a frame to the session's history without inference (e.g. the steps inside a chunk)."""
        self.client.observe(frame)

    def act(self, frame: dict[str, np.ndarray]) -> np.ndarray:
        return self.client.get_action(frame)

    def close(self) -> None:
        self.client.close()
