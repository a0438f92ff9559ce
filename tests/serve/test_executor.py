"""The action-chunk executor on a fake clock (deterministic), then once against a real server."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from serve_helpers import make_frame

from isp.serve.client import PolicyClient
from isp.serve.executor import ChunkExecutor


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds


class FakeRequester:
    """A background request that takes ``latency`` seconds of fake time. Action i of the chunk
    carries its own due time t_obs + i dt in column 0, so the test can check when it ran."""

    def __init__(self, clock: FakeClock, latency: float, dt: float, k: int = 8):
        self.clock, self.latency, self.dt, self.k = clock, latency, dt, k
        self.started: list[tuple[float, list]] = []
        self._pending: float | None = None

    @property
    def busy(self) -> bool:
        return self._pending is not None

    def start(self, frames, t_obs):
        assert self._pending is None
        self.started.append((t_obs, frames))
        self._pending = t_obs

    def poll(self):
        if self._pending is None or self.clock() < self._pending + self.latency - 1e-9:
            return None
        t_obs, self._pending = self._pending, None
        actions = np.zeros((self.k, 10), np.float32)
        actions[:, 0] = t_obs + self.dt * np.arange(self.k)
        return actions, t_obs

    def close(self):
        pass


def make_executor(latency, rate_hz=10.0, latency_estimate=0.2, n_obs_steps=2):
    clock = FakeClock()
    dt = 1.0 / rate_hz
    requester = FakeRequester(clock, latency, dt)
    executed = []
    ticks = iter(range(10**6))
    executor = ChunkExecutor(
        requester,
        get_frame=lambda: {"tick": next(ticks)},
        on_action=lambda action, now: executed.append((float(action[0]), now)),
        rate_hz=rate_hz,
        n_obs_steps=n_obs_steps,
        latency_estimate=latency_estimate,
        clock=clock,
        sleep=clock.sleep,
    )
    return executor, requester, executed


def test_actions_run_on_time_and_latency_is_hidden():
    executor, requester, executed = make_executor(latency=0.25)
    stats = executor.run(n_ticks=60)
    # every executed action ran at its own due time, never late
    for due, now in executed:
        assert abs(due - now) < 1e-6
    # the first chunk arrives after 0.25 s: ticks 0..2 starve and its actions 0..2 are dropped;
    # after that a chunk always arrives before the previous one runs out
    assert stats.starved == 3 and stats.executed == 57
    # each chunk after the first is installed 3 ticks after its observation: actions 0..2 dropped
    assert stats.dropped == 3 * (stats.requests - (1 if requester.busy else 0))
    times = [now for _, now in executed]
    assert np.allclose(np.diff(times), 0.1)


def test_lead_follows_the_measured_latency():
    executor, requester, executed = make_executor(latency=0.35, latency_estimate=0.1)
    stats = executor.run(n_ticks=60)
    assert executor.lead == 4 + 1  # measured 0.4 s (arrival seen at the next tick) -> 4 ticks + margin
    for due, now in executed:
        assert abs(due - now) < 1e-6
    assert stats.starved == 4  # only while the first chunk is on its way


def test_latency_over_half_a_chunk_starves_but_is_never_late():
    executor, requester, executed = make_executor(latency=0.55)
    stats = executor.run(n_ticks=60)
    for due, now in executed:
        assert abs(due - now) < 1e-6
    # one request in flight at a time: each 8-step chunk yields 8 - 6 actions per 6-tick cycle
    assert stats.starved > 30 and stats.executed > 10


def test_requests_carry_consecutive_frames():
    executor, requester, _ = make_executor(latency=0.25, n_obs_steps=2)
    executor.run(n_ticks=30)
    for t_obs, frames in requester.started[1:]:
        ticks = [f["tick"] for f in frames]
        assert ticks == [round(t_obs * 10) - 1, round(t_obs * 10)]


def test_overrun_skips_missed_ticks():
    executor, requester, executed = make_executor(latency=0.25)
    clock = executor.clock
    slow = executor.on_action

    def on_action(action, now):
        slow(action, now)
        if len(executed) == 5:
            clock.now += 0.35  # the robot call blocked for 3.5 ticks

    executor.on_action = on_action
    stats = executor.run(n_ticks=40)
    assert stats.overruns == 3
    for due, now in executed:
        assert abs(due - now) < 1e-6  # still never late: passed actions were dropped


def test_run_needs_a_stop_condition():
    executor, _, _ = make_executor(latency=0.1)
    with pytest.raises(ValueError, match="stops by itself"):
        executor.run()


def test_against_real_server(server, policy):
    rng = np.random.default_rng(1)
    frames = [make_frame(rng) for _ in range(4)]
    ticks = itertools.cycle(frames)
    received = []
    with PolicyClient(server.url) as client:
        client.reset(seed=0)
        with ChunkExecutor.from_client(
            client, lambda: next(ticks), lambda a, now: received.append((a, now)), rate_hz=20.0
        ) as executor:
            # stops by itself: after 10 executed actions, or after 60 s on a very busy machine
            stats = executor.run(duration=60.0, should_stop=lambda: len(received) >= 10)
        assert client.latency.count >= stats.requests - 1
    assert stats.requests >= 2 and stats.executed >= 10
    assert all(a.shape == (10,) and np.isfinite(a).all() for a, _ in received)
    assert all(b > a for (_, a), (_, b) in zip(received, received[1:]))


def test_frame_capture_time_sets_the_chunk_time():
    """A frame captured 0.1 s before the tick: its chunk's actions are due 0.1 s earlier."""
    executor, requester, executed = make_executor(latency=0.25)
    ticks = iter(range(10**6))
    executor.get_frame = lambda: ({"tick": next(ticks)}, executor.clock() - 0.1)
    stats = executor.run(n_ticks=30)
    assert requester.started[0][0] == pytest.approx(-0.1)
    for due, now in executed:
        assert abs(due - now) < 1e-6  # action i of a chunk observed at t runs at t + i dt
    assert stats.dropped >= 4  # the first chunk arrives 0.35 s after its observation: 0..3 passed
