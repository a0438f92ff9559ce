"""The evaluation runner's ``Agent`` protocol over the network: the simulator plays the robot and
every action chunk comes from a policy server, exactly as a real robot would get it."""

from __future__ import annotations

import numpy as np

from isp.serve.client import PolicyClient


class RemoteAgent:
    """``reset()`` / ``act(frame) -> (n_action_steps, 10)`` backed by a :class:`PolicyClient`.

    ``seed`` (or ``reset(seed)``) seeds the server session's sampling at every episode start, so
    an episode is reproducible and can be compared action for action with an in-process
    :class:`~isp.serve.session.SeededAgent` given the same seed.
    """

    def __init__(self, url: str, token: str | None = None, seed: int | None = None, timeout: float = 60.0):
        self.client = PolicyClient(url, token=token, timeout=timeout)
        self.seed = seed

    def reset(self, seed: int | None = None) -> None:
        self.client.reset(self.seed if seed is None else seed)

    def act(self, frame: dict[str, np.ndarray]) -> np.ndarray:
        return self.client.get_action(frame)

    def close(self) -> None:
        self.client.close()
