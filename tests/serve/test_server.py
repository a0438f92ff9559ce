"""The policy server against bad input and load; every test talks to a server on a free loopback port."""

from __future__ import annotations

import ctypes
import json
import threading
import time
import urllib.request
from concurrent.futures import ThreadPoolExecutor

import msgpack
import numpy as np
import pytest
import torch
from serve_helpers import make_frame
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from isp.errors import ConfigError
from isp.policies.agent import SeededAgent
from isp.serve import protocol
from isp.serve.client import PolicyClient
from isp.serve.protocol import ProtocolError, RemoteError, ServeConnectionError
from isp.serve.server import PolicyServer, ServerThread, is_loopback


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def raw(url):
    return connect(url, compression=None, proxy=None, max_size=None)


def openmp_threads() -> int:
    """The calling thread's OpenMP thread count, read as is: torch.get_num_threads() would first apply
    the process-wide count, which torch does lazily, at a thread's first parallel ATen op, so oneDNN
    convolutions and MKL matmuls that come before it run with OpenMP's default."""
    try:
        return ctypes.CDLL(None).omp_get_max_threads()
    except AttributeError:
        pytest.skip("this torch build exposes no OpenMP runtime")


@pytest.fixture
def unusual_threads():
    """Torch set to a thread count that a new thread does not start with; restored afterwards."""
    with ThreadPoolExecutor(1) as pool:
        fresh = pool.submit(openmp_threads).result()
    before = torch.get_num_threads()
    threads = 2 if fresh == 1 else 1
    torch.set_num_threads(threads)
    try:
        yield threads
    finally:
        torch.set_num_threads(before)


def test_inference_thread_uses_the_servers_thread_count(policy, unusual_threads):
    """The worker computes with the creating thread's count (or ``num_threads``), from its first op on."""
    for server, threads in ((PolicyServer(policy), unusual_threads), (PolicyServer(policy, num_threads=3), 3)):
        try:
            assert server.num_threads == threads
            assert server._worker.submit(openmp_threads).result() == threads
        finally:
            server._worker.shutdown()
    with pytest.raises(ConfigError, match="num_threads must be at least 1"):
        PolicyServer(policy, num_threads=0)


def wait_for(predicate, timeout=30.0):
    """Poll ``predicate`` until it holds (True) or ``timeout`` s pass (False); a loaded CI machine may
    take seconds, and a passing wait returns at once."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return False


def test_health_and_metadata(server, policy):
    with PolicyClient(server.url) as client:
        health = client.health()
        assert health["status"] == "ok" and health["sessions"] == 1
        meta = client.metadata
    config = policy.config
    assert meta["policy"] == policy.name
    assert (meta["n_obs_steps"], meta["n_action_steps"]) == (config.n_obs_steps, config.n_action_steps)
    assert meta["action"]["shape"] == [config.n_action_steps, 10]
    assert meta["action"]["layout"] == {"position": [0, 3], "rot6d": [3, 9], "gripper": [9, 10]}
    assert meta["observation"]["eef_quat"]["shape"] == [4]
    assert meta["image_preprocessing"]["camera"] == {"crop": None, "resize": None, "interpolation": "area"}
    assert meta["image_preprocessing"]["policy_image_shape"] == list(config.image_shape)
    # plain HTTP health check, for load balancers and curl
    with urllib.request.urlopen(f"http://127.0.0.1:{server.server.port}/health", timeout=5) as response:
        assert json.loads(response.read())["status"] == "ok"


def test_actions_match_in_process_agent(server, policy, rng):
    frames = [make_frame(rng) for _ in range(2)]
    reference = SeededAgent(policy)
    reference.reset(seed=7)
    expected = [reference.act(f) for f in frames]
    with PolicyClient(server.url) as client:
        client.reset(seed=7)
        got = [client.get_action(f) for f in frames]
        latency = client.latency
    for e, g in zip(expected, got):
        assert g.shape == (policy.config.n_action_steps, 10)
        np.testing.assert_array_equal(g, e)
    assert latency.count == 2 and latency.last_rtt_ms >= latency.last_inference_ms > 0


def test_history_is_per_session(server, policy, rng):
    frames_a = [make_frame(rng) for _ in range(2)]  # two frames fill the n_obs_steps=2 history
    frames_b = [make_frame(rng) for _ in range(2)]
    expected = []
    for seed, frames in ((1, frames_a), (2, frames_b)):
        agent = SeededAgent(policy)
        agent.reset(seed)
        expected.append([agent.act(f) for f in frames])
    with PolicyClient(server.url) as a, PolicyClient(server.url) as b:
        a.reset(seed=1)
        b.reset(seed=2)
        for i in range(2):  # interleaved: each session must only see its own frames
            np.testing.assert_array_equal(a.get_action(frames_a[i]), expected[0][i])
            np.testing.assert_array_equal(b.get_action(frames_b[i]), expected[1][i])


def test_observe_appends_to_history(server, policy, rng):
    f1, f2 = make_frame(rng), make_frame(rng)
    agent = SeededAgent(policy)
    agent.reset(seed=3)
    agent.observe(f1)
    expected = agent.act(f2)
    with PolicyClient(server.url) as client:
        client.reset(seed=3)
        client.observe(f1)
        np.testing.assert_array_equal(client.get_action(f2), expected)


def _bad_frames(rng):
    good = make_frame(rng)
    nan = dict(good, eef_pos=np.array([0.0, np.nan, 0.9]))
    return [
        ({k: v for k, v in good.items() if k != "gripper_qpos"}, "missing \\['gripper_qpos'\\]"),
        (dict(good, wrist=good["image"]), "unexpected \\['wrist'\\]"),
        (dict(good, eef_pos=np.zeros(4)), "'eef_pos'.*shape \\(3,\\).*got shape \\(4,\\)"),
        (dict(good, image=good["image"].astype(np.float32)), "'image'.*uint8.*float32"),
        (dict(good, image=good["image"][..., :1]), "'image'.*\\(H, W, 3\\)"),
        (dict(good, image=good["image"][:40, :40]), "40x40.*smaller than the policy's"),
        (dict(good, gripper_qpos=np.array([1, 2], np.int64)), "'gripper_qpos'.*float32/float64.*int64"),
        (nan, "'eef_pos': contains NaN"),
        (dict(good, eef_quat=np.array([0.0, 0.0, 0.0, 0.5])), "unit quaternion.*norm 0.5"),
    ]


def test_malformed_frames_get_clear_errors_and_session_survives(server, rng):
    with PolicyClient(server.url) as client:
        for frame, match in _bad_frames(rng):
            with pytest.raises(RemoteError, match=match) as info:
                client.get_action(frame)
            assert info.value.code == protocol.BAD_REQUEST
        assert client.get_action(make_frame(rng)).shape[1] == 10  # same connection still serves


def test_image_size_change_needs_reset(server, rng):
    with PolicyClient(server.url) as client:
        client.get_action(make_frame(rng, size=84))
        with pytest.raises(RemoteError, match="96x96 .* but this episode's frames are 84x84; reset"):
            client.get_action(make_frame(rng, size=96))
        client.get_action(make_frame(rng, size=84))  # the history was left as it was
        client.reset()
        assert client.get_action(make_frame(rng, size=96)).shape[1] == 10


def test_malformed_messages(server, rng):
    with raw(server.url) as ws:

        def ask(payload):
            ws.send(payload)
            return msgpack.unpackb(ws.recv(timeout=10))

        assert "not valid msgpack" in ask(b"\xc1garbage")["message"]
        assert "unknown message type 'fly'" in ask(msgpack.packb({"type": "fly"}))["message"]
        assert "'seed' must be an integer" in ask(msgpack.packb({"type": "reset", "seed": "x"}))["message"]
        assert "'obs' must be a map" in ask(msgpack.packb({"type": "infer", "obs": [1, 2]}))["message"]
        ws.send("a text frame")
        assert "text frame" in msgpack.unpackb(ws.recv(timeout=10))["message"]
        lying = protocol.encode_array(np.zeros(3))
        lying["shape"] = [300, 300]
        frame = {k: protocol.encode_array(v) for k, v in make_frame(rng).items()}
        reply = ask(protocol.pack({"type": "infer", "obs": dict(frame, eef_pos=lying)}))
        assert reply["code"] == "bad_request" and "do not match shape (300, 300)" in reply["message"]
        assert ask(protocol.pack({"type": "infer", "id": 5, "obs": frame}))["type"] == "action"


def test_oversized_payload_closes_only_that_connection(policy, rng):
    with ServerThread(PolicyServer(policy, max_payload=64 * 1024)) as server:
        big = make_frame(rng, size=224)  # 150 kB image
        with raw(server.url) as ws:
            ws.send(protocol.pack({"type": "infer", "obs": big}))
            with pytest.raises(ConnectionClosed) as info:
                ws.recv(timeout=10)
            assert info.value.rcvd.code == 1009
        with PolicyClient(server.url) as client:
            with pytest.raises(ProtocolError, match="exceeds the server's limit of 65536 bytes"):
                client.get_action(big)  # refused before sending
            assert client.get_action(make_frame(rng)).shape[1] == 10
        assert wait_for(lambda: server.call(lambda: len(server.server.sessions)) == 0)


def test_disconnect_mid_request(server, rng):
    release = threading.Event()
    server.server._worker.submit(release.wait, 30)  # hold the worker: the requests below stay queued
    try:
        frame = protocol.pack({"type": "infer", "obs": make_frame(rng)})
        for _ in range(3):
            with raw(server.url) as ws:
                ws.send(frame)
                with pytest.raises(TimeoutError):
                    ws.recv(timeout=0.1)  # queued, not answered; then the client is gone
        assert wait_for(lambda: server.call(lambda: len(server.server.sessions)) == 0)
    finally:
        release.set()
    assert wait_for(lambda: server.call(lambda: server.server._jobs) == 0)
    assert server.server.requests_served == 0  # the orphaned requests were skipped, not computed
    with PolicyClient(server.url) as client:
        assert client.get_action(make_frame(rng)).shape[1] == 10


def test_work_queue_is_bounded(policy, rng):
    with ServerThread(PolicyServer(policy, max_sessions=2)) as server:
        release = threading.Event()
        server.server._worker.submit(release.wait, 30)
        try:
            frame = protocol.pack({"type": "infer", "obs": make_frame(rng)})
            for _ in range(2):  # two clients queue a request each and leave
                with raw(server.url) as ws:
                    ws.send(frame)
                    with pytest.raises(TimeoutError):
                        ws.recv(timeout=0.1)
            assert wait_for(lambda: server.call(lambda: len(server.server.sessions)) == 0)
            with PolicyClient(server.url) as client:
                with pytest.raises(RemoteError, match="server busy: 2 requests queued") as info:
                    client.get_action(make_frame(rng))
                assert info.value.code == "busy"
                release.set()
                assert wait_for(lambda: server.call(lambda: server.server._jobs) == 0)
                assert client.get_action(make_frame(rng)).shape[1] == 10
        finally:
            release.set()


def test_second_request_in_flight_is_busy(server, rng):
    frame = protocol.pack({"type": "infer", "id": 1, "obs": make_frame(rng)})
    with raw(server.url) as ws:
        ws.send(frame)
        ws.send(frame)
        replies = [msgpack.unpackb(ws.recv(timeout=30)) for _ in range(2)]
    assert sorted(r["type"] for r in replies) == ["action", "error"]
    assert next(r for r in replies if r["type"] == "error")["code"] == "busy"


def test_sixteen_clients_at_once(server, policy, rng):
    frame = make_frame(rng)
    seeds = [i % 4 for i in range(16)]  # 4 clients per seed: each must get its own seed's answer
    expected = {}
    for seed in set(seeds):
        agent = SeededAgent(policy)
        agent.reset(seed)
        expected[seed] = agent.act(frame)
    results, errors = {}, []

    def robot(i):
        try:
            with PolicyClient(server.url, timeout=120) as client:
                client.reset(seed=seeds[i])
                results[i] = client.get_action(frame)
        except Exception as exc:  # collected and reported below
            errors.append(exc)

    threads = [threading.Thread(target=robot, args=(i,)) for i in range(16)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert not errors, errors
    for i, seed in enumerate(seeds):
        np.testing.assert_array_equal(results[i], expected[seed])
    assert wait_for(lambda: server.call(lambda: len(server.server.sessions)) == 0)


def test_session_cap(policy, rng):
    with ServerThread(PolicyServer(policy, max_sessions=2)) as server:
        a, b = PolicyClient(server.url), PolicyClient(server.url)
        with pytest.raises(ServeConnectionError, match="HTTP 503: server full: 2 sessions"):
            PolicyClient(server.url)
        a.close()
        assert wait_for(lambda: server.call(lambda: len(server.server.sessions)) == 1)
        with PolicyClient(server.url) as c:
            assert c.get_action(make_frame(rng)).shape[1] == 10
        b.close()


def test_token(policy, rng):
    with ServerThread(PolicyServer(policy, token="s3cret")) as server:
        for token in (None, "wrong"):
            with pytest.raises(ServeConnectionError, match="HTTP 401: missing or wrong token"):
                PolicyClient(server.url, token=token)
        with PolicyClient(server.url, token="s3cret") as client:
            assert client.get_action(make_frame(rng)).shape[1] == 10
        with urllib.request.urlopen(f"http://127.0.0.1:{server.server.port}/health", timeout=5) as response:
            assert json.loads(response.read()) == {"status": "ok"}  # nothing more without the token


def test_token_required_beyond_loopback(policy):
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("") and not is_loopback("robot.lab")
    for host in ("0.0.0.0", "192.168.1.20", "robot-server.local"):
        with pytest.raises(ConfigError, match="--token is required"):
            PolicyServer(policy, host=host)


def test_unseeded_sampling_needs_no_generator(server, rng):
    with PolicyClient(server.url) as client:
        client.reset()
        assert np.isfinite(client.get_action(make_frame(rng))).all()


def test_health_answered_while_inference_runs(server, rng):
    """The worker is held busy (as by a slow model); health and metadata must still be answered."""
    release = threading.Event()
    server.server._worker.submit(release.wait, 30)  # occupy the single inference worker
    try:
        with raw(server.url) as busy, PolicyClient(server.url) as probe:
            busy.send(protocol.pack({"type": "infer", "id": 1, "obs": make_frame(rng)}))
            assert probe.health()["status"] == "ok"
            with pytest.raises(TimeoutError):
                busy.recv(timeout=0.2)  # its inference is still queued
            release.set()
            assert msgpack.unpackb(busy.recv(timeout=30))["type"] == "action"
    finally:
        release.set()


def test_policy_state_is_per_session(rng, unusual_threads):
    """ACT's temporal ensembling keeps chunks inside the policy: interleaved robots must not mix them
    (each session's deep copy answers bit for bit as the original)."""
    import isp

    act = isp.make_policy("act", preset="tiny", temporal_ensemble=True, n_action_steps=2).eval()
    frames = {name: [make_frame(rng) for _ in range(3)] for name in "ab"}
    expected = {}
    for name in "ab":
        agent = SeededAgent(act)
        agent.reset()
        expected[name] = [agent.act(f) for f in frames[name]]
    with ServerThread(PolicyServer(act)) as server, PolicyClient(server.url) as a, PolicyClient(server.url) as b:
        assert a.metadata["model_per_session"]
        for i in range(3):
            np.testing.assert_array_equal(a.get_action(frames["a"][i]), expected["a"][i])
            np.testing.assert_array_equal(b.get_action(frames["b"][i]), expected["b"][i])


@pytest.mark.slow
@pytest.mark.parametrize("name", ["isp_so3"])
def test_serves_isp(name, rng, unusual_threads):
    """The paper's policy through the server answers as it does in-process (ACT: test above), bit for
    bit also when this thread's torch thread count is not the one a new thread starts with."""
    import isp

    torch.manual_seed(0)
    policy = isp.make_policy(name, preset="tiny").eval()
    frame = make_frame(rng)
    agent = SeededAgent(policy)
    agent.reset(seed=5)
    expected = agent.act(frame)
    with ServerThread(PolicyServer(policy)) as server, PolicyClient(server.url, timeout=120) as client:
        assert client.metadata["policy"] == name
        client.reset(seed=5)
        np.testing.assert_array_equal(client.get_action(frame), expected)


def test_server_runs_the_checkpoint_camera_pipeline(policy, tmp_path, rng):
    """A GoPro-sized frame goes through the camera pipeline stored in the checkpoint, on the server."""
    from isp.data.camera import CameraPipeline
    from isp.serve.server import server_from_checkpoint

    camera = CameraPipeline(crop=480, resize=84)
    path = policy.save_pretrained(tmp_path / "ckpt", metadata={"camera": camera.to_dict()})
    raw_frame = dict(make_frame(rng), image=rng.integers(0, 256, (720, 720, 3), dtype=np.uint8))
    agent = SeededAgent(policy)
    agent.reset(seed=11)
    expected = agent.act(dict(raw_frame, image=camera(raw_frame["image"])))
    with ServerThread(server_from_checkpoint(path)) as server, PolicyClient(server.url) as client:
        assert client.metadata["image_preprocessing"]["camera"] == camera.to_dict()
        assert client.metadata["observation"]["image"]["min_size"] == [480, 480]
        client.reset(seed=11)
        np.testing.assert_array_equal(client.get_action(raw_frame), expected)
        with pytest.raises(RemoteError, match="400x400 is smaller than the camera crop 480x480"):
            client.get_action(dict(raw_frame, image=raw_frame["image"][:400, :400]))


@pytest.fixture(scope="module")
def tls_files(tmp_path_factory):
    import shutil
    import subprocess

    if shutil.which("openssl") is None:
        pytest.skip("openssl is needed to make a test certificate")
    d = tmp_path_factory.mktemp("tls")
    subprocess.run(
        [
            "openssl",
            "req",
            "-x509",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-days",
            "1",
            "-subj",
            "/CN=localhost",
            "-addext",
            "subjectAltName=IP:127.0.0.1,DNS:localhost",
            "-keyout",
            str(d / "key.pem"),
            "-out",
            str(d / "cert.pem"),
        ],
        check=True,
        capture_output=True,
    )
    return d / "cert.pem", d / "key.pem"


def test_tls(policy, rng, tls_files, tmp_path):
    from isp.serve.server import tls_context

    cert, key = tls_files
    with ServerThread(PolicyServer(policy, token="s3cret", ssl_context=tls_context(cert, key))) as server:
        assert server.url.startswith("wss://127.0.0.1:")
        with PolicyClient(server.url, token="s3cret", cafile=str(cert)) as client:
            assert client.get_action(make_frame(rng)).shape[1] == 10
        with pytest.raises(ServeConnectionError, match="CERTIFICATE_VERIFY_FAILED|certificate verify failed"):
            PolicyClient(server.url, token="s3cret")  # an unknown self-signed certificate is refused
        with pytest.raises(ServeConnectionError, match="cannot connect"):
            PolicyClient(server.url.replace("wss://", "ws://"), token="s3cret", open_timeout=5)
    (tmp_path / "bad.pem").write_text("not a certificate")
    with pytest.raises(ConfigError, match="not a matching PEM certificate"):
        tls_context(tmp_path / "bad.pem", key)
    with pytest.raises(ConfigError, match="not found"):
        tls_context(tmp_path / "missing.pem", key)


def test_latency_report(server, rng):
    with PolicyClient(server.url) as client:
        assert client.latency.count == 0 and np.isnan(client.latency.mean_rtt_ms)
        rtts = []
        for _ in range(3):
            start = time.perf_counter()
            client.get_action(make_frame(rng))
            rtts.append((time.perf_counter() - start) * 1e3)
        latency = client.latency
    assert latency.count == 3
    assert 0 < latency.last_inference_ms <= latency.last_rtt_ms <= rtts[-1]
    assert 0 < latency.mean_rtt_ms <= np.mean(rtts)  # each call measured inside the outer timing
    assert latency.last_overhead_ms >= 0 and latency.last_queue_ms >= 0
