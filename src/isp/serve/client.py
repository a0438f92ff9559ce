"""The robot side of the policy server: a synchronous client for robot code.

    with PolicyClient("ws://127.0.0.1:8765") as client:
        client.reset()
        actions = client.get_action(frame)   # (n_action_steps, 10) absolute world-frame actions

The server keeps the observation history of this connection (its session), so each call sends
only the latest frame. Latency is measured per request (``client.latency``): the round trip seen
here and the inference time (and queueing) reported by the server.
"""

from __future__ import annotations

import contextlib
import itertools
import ssl
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidStatus, InvalidURI
from websockets.sync.client import ClientConnection, connect

from isp.serve import protocol
from isp.serve.protocol import ProtocolError, RemoteError, ServeConnectionError

CLOSE_MESSAGE_TOO_BIG = 1009


@dataclass(frozen=True)
class Latency:
    """Milliseconds over the ``count`` inference requests so far (``nan`` before the first)."""

    count: int
    last_rtt_ms: float
    mean_rtt_ms: float
    last_inference_ms: float
    mean_inference_ms: float
    last_queue_ms: float

    @property
    def last_overhead_ms(self) -> float:
        """Round trip minus server-side work: transport, encoding, decoding, validation."""
        return self.last_rtt_ms - self.last_inference_ms - self.last_queue_ms


class PolicyClient:
    """Synchronous WebSocket client of ``isp serve``; safe to share between threads (one request at a time)."""

    def __init__(
        self,
        url: str,
        token: str | None = None,
        timeout: float = 30.0,
        open_timeout: float = 10.0,
        cafile: str | None = None,
    ):
        """``url`` ws://host:port or wss://host:port; ``cafile`` trusts a (self-signed) server certificate."""
        self.url = url
        self.timeout = timeout
        headers = {"Authorization": f"Bearer {token}"} if token else None
        self._stack = contextlib.ExitStack()
        try:
            # entered as a context manager: websockets >= 17.1 deprecates bare connect()
            self._ws: ClientConnection = self._stack.enter_context(
                connect(
                    url,
                    additional_headers=headers,
                    compression=None,
                    max_size=16 * 2**20,
                    open_timeout=open_timeout,
                    proxy=None,
                    **({"ssl": ssl.create_default_context(cafile=cafile)} if cafile else {}),
                )
            )
        except InvalidStatus as exc:
            body = exc.response.body.decode(errors="replace").strip()
            raise ServeConnectionError(
                f"{url}: server refused the connection: HTTP {exc.response.status_code}: {body}"
            ) from None
        except (OSError, TimeoutError, InvalidHandshake, InvalidURI) as exc:  # ssl.SSLError is an OSError
            raise ServeConnectionError(f"{url}: cannot connect ({type(exc).__name__}: {exc})") from None
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        # running sums, so a robot running for days keeps constant memory
        self._count = 0
        self._rtt_sum = self._inference_sum = 0.0
        self._last = (float("nan"), float("nan"), float("nan"))  # rtt, inference, queue (ms)
        try:
            self.metadata: dict[str, Any] = self._request({"type": "metadata"})["metadata"]
        except BaseException:
            self.close()
            raise

    # ----- the API -------------------------------------------------------------------------
    def health(self) -> dict[str, Any]:
        return self._request({"type": "health"})

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode: clear the session's history; ``seed`` makes its sampling deterministic."""
        self._request({"type": "reset", "seed": seed})

    def observe(self, frame: dict[str, np.ndarray]) -> None:
        """Append a frame to the session's history without inference."""
        self._request({"type": "observe", "obs": _as_arrays(frame)})

    def get_action(self, frame: dict[str, np.ndarray]) -> np.ndarray:
        """Latest frame -> (n_action_steps, 10) float32 absolute actions for steps t, t+1, ..."""
        start = time.perf_counter()
        reply = self._request({"type": "infer", "obs": _as_arrays(frame)})
        rtt = (time.perf_counter() - start) * 1e3
        action = np.array(protocol.decode_array(reply.get("action"), "action"), dtype=np.float32)
        expected = tuple(self.metadata["action"]["shape"])
        if action.shape != expected:
            raise ProtocolError(f"server answered an action of shape {action.shape}, expected {expected}")
        inference, queue = float(reply["inference_ms"]), float(reply["queue_ms"])
        self._count += 1
        self._rtt_sum += rtt
        self._inference_sum += inference
        self._last = (rtt, inference, queue)
        return action

    @property
    def latency(self) -> Latency:
        n = self._count
        rtt, inference, queue = self._last
        mean_rtt = self._rtt_sum / n if n else float("nan")
        mean_inference = self._inference_sum / n if n else float("nan")
        return Latency(n, rtt, mean_rtt, inference, mean_inference, queue)

    def close(self) -> None:
        self._stack.close()

    def __enter__(self) -> PolicyClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----- transport -----------------------------------------------------------------------
    def _request(self, message: dict[str, Any]) -> dict[str, Any]:
        """Send one request and wait for its reply; server errors raise :class:`RemoteError`."""
        with self._lock:
            request_id = next(self._ids)
            payload = protocol.pack({**message, "id": request_id})
            limit = getattr(self, "metadata", {}).get("max_payload")
            if limit is not None and len(payload) > limit:
                raise ProtocolError(
                    f"{message['type']} message of {len(payload)} bytes exceeds the server's limit of {limit} bytes"
                )
            try:
                self._ws.send(payload)
                raw = self._ws.recv(timeout=self.timeout)
            except TimeoutError:
                self.close()
                raise ServeConnectionError(
                    f"{self.url}: no reply to {message['type']!r} within {self.timeout} s; connection closed"
                ) from None
            except ConnectionClosed as exc:
                raise ServeConnectionError(f"{self.url}: {_describe_close(exc)}") from None
        reply = protocol.unpack(raw)
        if reply["type"] == "error":
            raise RemoteError(str(reply.get("code")), str(reply.get("message")))
        if reply.get("id") != request_id:
            raise ProtocolError(f"reply id {reply.get('id')!r} does not match request id {request_id}")
        return reply


def _as_arrays(frame: dict[str, Any]) -> dict[str, np.ndarray]:
    if not isinstance(frame, dict):
        raise ProtocolError(f"a frame must be a dict of arrays, got {type(frame).__name__}")
    return {key: np.asarray(value) for key, value in frame.items()}


def _describe_close(exc: ConnectionClosed) -> str:
    close = exc.rcvd or exc.sent
    if close is None:
        return "connection lost without a close frame"
    if close.code == CLOSE_MESSAGE_TOO_BIG:
        return f"connection closed by the server: message too big (code 1009, {close.reason or 'over max_payload'})"
    return f"connection closed (code {close.code}{', ' + close.reason if close.reason else ''})"
