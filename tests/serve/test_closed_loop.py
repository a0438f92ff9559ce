"""The simulator as the robot, driven through a loopback server, equals the in-process runner."""

from __future__ import annotations

import pytest

from isp.serve.closed_loop import compare_closed_loop


@pytest.mark.slow
def test_network_closed_loop_matches_in_process(checkpoint):
    result = compare_closed_loop(checkpoint, "lift", seeds=[0, 1], env_kwargs={"horizon": 16})
    print(result.summary())
    assert [e.seed for e in result.remote.episodes] == [0, 1]
    assert result.episodes_match and result.remote.success_rate == result.local.success_rate
    assert result.chunks_match
    assert sum(len(v) for v in result.remote_chunks.values()) == 4  # 2 episodes x 16 steps / 8 per chunk
    # the comparison can fail: different episode seeds give different actions
    assert result.local_chunks[0] != result.local_chunks[1]
