"""Robot-side action-chunk executor: a fixed-rate control loop that hides inference latency.

Each chunk is timestamped with the time t_obs of the observation it was computed from; its
action i is due at t_obs + i dt (dt = 1 / rate_hz), matching the policy's convention that action
0 belongs to the observation's own step. Every tick the loop

1. captures a frame (``get_frame()``), keeping the last ``n_obs_steps`` as the request history;
   ``get_frame`` may return ``(frame, t_capture)`` on ``clock``'s time base (e.g. a camera that
   delivers frames 50 ms old), else the frame is stamped with the tick time;
2. installs a chunk that has arrived (it supersedes what is left of the previous one);
3. executes the due action, ``on_action(action, now)`` with action i = round((now - t_obs) / dt);
   actions whose time has passed (skipped while the request was in flight) are dropped, never
   executed late; with nothing due the tick is counted as starved and nothing is sent (an
   absolute-pose robot holds its last target);
4. starts the next request in the background once at most ``lead`` actions are left, with
   ``lead = ceil(latency / dt) + margin_steps`` and ``latency`` the longest of the last few measured
   request times (initially ``latency_estimate``), so the next chunk lands before this one ends.
   With one request in flight at a time this hides latencies up to about half a chunk
   (n_action_steps dt / 2); beyond that the loop starves between chunks but is never late.

``clock`` and ``sleep`` are injectable (a fake clock makes the loop deterministic in tests), and
so is the requester (the background worker).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Protocol

import numpy as np

Frame = dict[str, np.ndarray]
RequestFn = Callable[[list[Frame]], np.ndarray]


class Requester(Protocol):
    """Computes a chunk from a frame history in the background."""

    @property
    def busy(self) -> bool: ...

    def start(self, frames: list[Frame], t_obs: float) -> None: ...

    def poll(self) -> tuple[np.ndarray, float] | None:
        """(actions (k, 10), t_obs) once finished (once), else None; re-raises the request's error."""

    def close(self) -> None: ...


class ThreadedRequester:
    """Runs ``request(frames)`` on one background thread."""

    def __init__(self, request: RequestFn):
        self._request = request
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="isp-chunk-request")
        self._future: Future | None = None
        self._t_obs = 0.0

    @property
    def busy(self) -> bool:
        return self._future is not None

    def start(self, frames: list[Frame], t_obs: float) -> None:
        if self._future is not None:
            raise RuntimeError("a request is already in flight")
        self._t_obs = t_obs
        self._future = self._pool.submit(self._request, frames)

    def poll(self) -> tuple[np.ndarray, float] | None:
        if self._future is None or not self._future.done():
            return None
        future, self._future = self._future, None
        return future.result(), self._t_obs

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def client_request(client) -> RequestFn:
    """A request function over a :class:`~isp.serve.client.PolicyClient`: the older frames of the
    history are sent with ``observe`` and the latest with ``get_action``, so the server's history
    holds consecutive control steps, as in training."""

    def request(frames: list[Frame]) -> np.ndarray:
        for frame in frames[:-1]:
            client.observe(frame)
        return client.get_action(frames[-1])

    return request


@dataclass
class _Chunk:
    actions: np.ndarray  # (k, 10)
    t_obs: float
    next_index: int = 0  # first action not yet executed or dropped


@dataclass
class ExecutorStats:
    ticks: int = 0
    executed: int = 0
    dropped: int = 0  # actions whose time passed before they could run
    superseded: int = 0  # actions left unexecuted when a newer chunk arrived
    starved: int = 0  # ticks with no action due
    requests: int = 0
    overruns: int = 0  # ticks missed because a tick took longer than dt
    latency_s: float = 0.0


class ChunkExecutor:
    """Fixed-rate executor of action chunks (see the module docstring)."""

    def __init__(
        self,
        request: RequestFn | Requester,
        get_frame: Callable[[], Frame | tuple[Frame, float]],
        on_action: Callable[[np.ndarray, float], None],
        rate_hz: float,
        *,
        n_obs_steps: int = 1,
        latency_estimate: float = 0.2,
        margin_steps: int = 1,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ):
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        self.requester: Requester = ThreadedRequester(request) if callable(request) else request
        self.get_frame, self.on_action = get_frame, on_action
        self.dt = 1.0 / rate_hz
        self.margin_steps = margin_steps
        self.clock, self.sleep = clock, sleep
        self.frames: deque[Frame] = deque(maxlen=n_obs_steps)
        self._latencies: deque[float] = deque([latency_estimate], maxlen=5)
        self._request_started = 0.0
        self.chunk: _Chunk | None = None
        self.stats = ExecutorStats(latency_s=latency_estimate)

    @classmethod
    def from_client(cls, client, get_frame, on_action, rate_hz: float, **kwargs) -> ChunkExecutor:
        return cls(
            client_request(client),
            get_frame,
            on_action,
            rate_hz,
            n_obs_steps=int(client.metadata["n_obs_steps"]),
            **kwargs,
        )

    @property
    def lead(self) -> int:
        """Request the next chunk once at most this many actions are left."""
        return math.ceil(max(self._latencies) / self.dt - 1e-9) + self.margin_steps

    def step(self) -> None:
        """One control tick (no sleeping)."""
        now = self.clock()
        self.stats.ticks += 1
        captured = self.get_frame()
        frame, t_frame = captured if isinstance(captured, tuple) else (captured, now)
        self.frames.append(frame)
        result = self.requester.poll()
        if result is not None:
            actions, t_obs = result
            self._latencies.append(now - self._request_started)
            self.stats.latency_s = max(self._latencies)
            if self.chunk is not None:
                self.stats.superseded += len(self.chunk.actions) - self.chunk.next_index
            self.chunk = _Chunk(np.asarray(actions), t_obs)
        action = self._due(now)
        if action is None:
            self.stats.starved += 1
        else:
            self.stats.executed += 1
            self.on_action(action, now)
        remaining = -1 if self.chunk is None else len(self.chunk.actions) - self.chunk.next_index
        if not self.requester.busy and remaining <= self.lead:
            self._request_started = now
            self.stats.requests += 1
            self.requester.start(list(self.frames), t_frame)

    def _due(self, now: float) -> np.ndarray | None:
        chunk = self.chunk
        if chunk is None:
            return None
        index = round((now - chunk.t_obs) / self.dt)
        if index < chunk.next_index:  # a tick came early (clock jitter): nothing new is due
            return None
        if index >= len(chunk.actions):
            self.stats.dropped += len(chunk.actions) - chunk.next_index
            chunk.next_index = len(chunk.actions)
            return None
        self.stats.dropped += index - chunk.next_index
        chunk.next_index = index + 1
        return chunk.actions[index]

    def run(
        self, n_ticks: int | None = None, duration: float | None = None, should_stop: Callable[[], bool] | None = None
    ) -> ExecutorStats:
        """Tick at the fixed rate (absolute deadlines) until ``n_ticks``, ``duration`` or ``should_stop()``."""
        if n_ticks is None and duration is None and should_stop is None:
            raise ValueError("run() needs n_ticks, duration or should_stop, so that it stops by itself")
        start = self.clock()
        tick = 0
        while True:
            if n_ticks is not None and tick >= n_ticks:
                break
            if duration is not None and self.clock() - start >= duration:
                break
            if should_stop is not None and should_stop():
                break
            self.step()
            tick += 1
            deadline = start + tick * self.dt
            now = self.clock()
            if now > deadline + self.dt / 2:  # this tick's slot is lost: skip to the next future one
                missed = math.ceil((now - deadline) / self.dt)
                self.stats.overruns += missed
                tick += missed
                deadline = start + tick * self.dt
            self.sleep(max(0.0, deadline - now))
        return self.stats

    def close(self) -> None:
        """Wait for a request still in flight and stop the background thread."""
        self.requester.close()

    def __enter__(self) -> ChunkExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
