"""The policy server: one model, many robot sessions, over WebSocket + msgpack (asyncio).

* The model is loaded once and shared; each connection is a session with its own
  :class:`SeededAgent` (observation history, optional seeded sampling). A policy with
  per-episode state of its own (it overrides ``reset()``, e.g. ACT's temporal ensembling) gets
  a copy per session instead, so robots never share that state.
* Inference runs on ONE worker thread, so the event loop keeps answering health and metadata
  while a chunk is computed; each session has at most one request in flight (a second one is
  answered ``busy``) and the work queue holds at most ``max_sessions`` jobs, those of clients
  that disconnected included (they are skipped, not computed, when their turn comes).
  The worker runs torch with ``num_threads`` intra-op threads, by default those of the thread that
  built the server (a new thread would start with OpenMP's default, the core count, and a different
  reduction split), so on CPU a served policy answers bit for bit what it answers in-process.
* Memory is bounded: at most ``max_sessions`` connections (more are refused with HTTP 503),
  messages over ``max_payload`` bytes close the connection (WebSocket code 1009), at most
  ``MAX_QUEUE`` unread messages per connection, sessions dropped on disconnect.
* Loopback by default; binding any other address requires a token, checked (constant time)
  against ``Authorization: Bearer <token>`` at the handshake; with ``ssl_context`` (``isp serve
  --tls-cert/--tls-key``) the connection is encrypted (``wss://``), so the token is not sent in
  clear. ``GET /health`` answers plain HTTP(S).
"""

from __future__ import annotations

import asyncio
import copy
import hmac
import ipaddress
import itertools
import json
import logging
import os
import ssl
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from http import HTTPStatus
from typing import Any

import numpy as np
import torch
from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from isp.data.camera import CameraPipeline
from isp.errors import ConfigError
from isp.geometry.actions import GRIPPER, POSITION, ROT6D
from isp.policies.agent import FRAME_KEYS, SeededAgent, takes_generator
from isp.policies.base import CONFIG_FILE, OBS_KEYS, Policy, load_policy, read_checkpoint
from isp.serve import protocol
from isp.serve.protocol import BAD_REQUEST, BUSY, INTERNAL, ProtocolError
from isp.serve.session import validate_frame

DEFAULT_MAX_PAYLOAD = 8 * 2**20  # a raw 1080p RGB frame is 6.2 MB
DEFAULT_MAX_SESSIONS = 32
MAX_QUEUE = 2  # unread messages buffered per connection
LOOPBACK_NAMES = ("localhost",)

log = logging.getLogger("isp.serve")


def is_loopback(host: str) -> bool:
    """True only for addresses that cannot be reached from another machine."""
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a hostname or "": may resolve beyond loopback


@dataclass
class Session:
    id: int
    agent: SeededAgent
    pending: asyncio.Task | None = None
    closed: bool = False  # the client has gone: a job still queued for it is skipped


class PolicyServer:
    """Serves ``policy`` (already loaded, eval mode) to robot clients; see the module docstring."""

    def __init__(
        self,
        policy: Policy,
        *,
        camera: CameraPipeline | None = None,
        host: str = "127.0.0.1",
        port: int = 0,
        token: str | None = None,
        max_payload: int = DEFAULT_MAX_PAYLOAD,
        max_sessions: int = DEFAULT_MAX_SESSIONS,
        device: str = "cpu",
        checkpoint_metadata: dict[str, Any] | None = None,
        ssl_context: ssl.SSLContext | None = None,
        num_threads: int | None = None,
    ):
        if not is_loopback(host) and not token:
            raise ConfigError(f"binding {host!r} reaches beyond loopback: a --token is required (or bind 127.0.0.1)")
        if max_payload < 1024:
            raise ConfigError(f"max_payload must be at least 1024 bytes, got {max_payload}")
        if max_sessions < 1:
            raise ConfigError(f"max_sessions must be at least 1, got {max_sessions}")
        self.num_threads = torch.get_num_threads() if num_threads is None else num_threads
        if self.num_threads < 1:
            raise ConfigError(f"num_threads must be at least 1, got {self.num_threads}")
        self.device = torch.device(device)
        self.policy = policy.to(self.device).eval()
        self.camera = camera or CameraPipeline()
        self.host, self.port, self.token = host, port, token
        self.ssl_context = ssl_context
        self.max_payload, self.max_sessions = max_payload, max_sessions
        self.checkpoint_metadata = checkpoint_metadata or {}
        # A policy that overrides reset() keeps per-episode state (e.g. ACT's temporal ensembling):
        # sharing it would mix robots, so each session gets its own copy.
        self.per_session_model = type(policy).reset is not Policy.reset
        self.sessions: dict[int, Session | None] = {}  # None: being set up
        self._ids = itertools.count(1)
        self._worker = ThreadPoolExecutor(
            max_workers=1,
            thread_name_prefix="isp-infer",
            initializer=torch.set_num_threads,
            initargs=(self.num_threads,),
        )
        self._jobs = 0  # observe/infer jobs submitted to the worker and not finished
        self._server: Server | None = None
        self._started = time.monotonic()
        self.requests_served = 0

    # ----- lifecycle -----------------------------------------------------------------------
    async def start(self) -> int:
        """Bind and listen; returns the port (useful with ``port=0``)."""
        self._server = await serve(
            self._handle,
            self.host,
            self.port,
            process_request=self._process_request,
            ssl=self.ssl_context,
            compression=None,  # images barely compress; deflate would cost milliseconds per frame
            max_size=self.max_payload,
            max_queue=MAX_QUEUE,
            ping_interval=20,
            ping_timeout=20,
        )
        self.port = self._server.sockets[0].getsockname()[1]
        return self.port

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
        self._worker.shutdown(wait=False, cancel_futures=True)

    async def serve_forever(self) -> None:
        await self.start()
        assert self._server is not None
        await self._server.serve_forever()

    @property
    def url(self) -> str:
        host = self.host if ":" not in self.host else f"[{self.host}]"
        return f"{'wss' if self.ssl_context else 'ws'}://{host}:{self.port}"

    # ----- handshake -----------------------------------------------------------------------
    def _process_request(self, connection: ServerConnection, request: Request) -> Response | None:
        if request.path.split("?")[0] == "/health":  # unauthenticated: with a token, only the status
            body = self.health() if self.token is None else {"status": "ok"}
            return connection.respond(HTTPStatus.OK, json.dumps(body) + "\n")
        if self.token is not None:
            expected = f"Bearer {self.token}".encode()
            given = request.headers.get("Authorization", "").encode()
            if not hmac.compare_digest(given, expected):
                return connection.respond(
                    HTTPStatus.UNAUTHORIZED, "missing or wrong token (send 'Authorization: Bearer <token>')\n"
                )
        if len(self.sessions) >= self.max_sessions:
            return connection.respond(
                HTTPStatus.SERVICE_UNAVAILABLE, f"server full: {self.max_sessions} sessions open; retry later\n"
            )
        return None

    # ----- sessions ------------------------------------------------------------------------
    async def _handle(self, ws: ServerConnection) -> None:
        if len(self.sessions) >= self.max_sessions:  # two handshakes raced past the check above
            await ws.close(1013, f"server full: {self.max_sessions} sessions open")
            return
        session_id = next(self._ids)
        self.sessions[session_id] = None  # reserves the slot while the agent is built
        try:
            policy = self.policy
            if self.per_session_model:  # its own copy of the per-episode state (weights copied too)
                policy = await asyncio.get_running_loop().run_in_executor(None, copy.deepcopy, self.policy)
            agent = SeededAgent(policy, self.device)
            agent.reset()
        except BaseException:
            del self.sessions[session_id]
            raise
        session = Session(session_id, agent)
        self.sessions[session_id] = session
        try:
            async for payload in ws:
                await self._dispatch(ws, session, payload)
        except ConnectionClosed:
            pass
        finally:
            session.closed = True
            del self.sessions[session.id]

    async def _dispatch(self, ws: ServerConnection, session: Session, payload: bytes | str) -> None:
        request_id = None
        try:
            message = protocol.unpack(payload)
            request_id = message.get("id")
            kind = message["type"]
            if kind == "health":
                await self._send(ws, {"type": "health", "id": request_id, **self.health()})
            elif kind == "metadata":
                await self._send(ws, {"type": "metadata", "id": request_id, "metadata": self.metadata()})
            elif kind == "reset":
                seed = message.get("seed")
                if seed is not None and (not isinstance(seed, int) or isinstance(seed, bool)):
                    raise ProtocolError(f"'seed' must be an integer or nil, got {seed!r}")
                if session.pending is not None:
                    await asyncio.wait([session.pending])
                session.agent.reset(seed)
                await self._send(ws, {"type": "reset", "id": request_id})
            elif kind in ("observe", "infer"):
                if session.pending is not None:
                    await self._send(
                        ws,
                        protocol.error_message(
                            BUSY, "a request is already in flight on this session; wait for its reply", request_id
                        ),
                    )
                    return
                if self._jobs >= self.max_sessions:  # jobs of clients that left still count until skipped
                    await self._send(
                        ws,
                        protocol.error_message(
                            BUSY, f"server busy: {self._jobs} requests queued; retry later", request_id
                        ),
                    )
                    return
                frame = protocol.decode_frame(message.get("obs"), FRAME_KEYS)
                validate_frame(frame, self.camera, self.policy.config.image_shape)
                self._check_same_size(session, frame["image"].shape)
                self._jobs += 1
                session.pending = asyncio.create_task(self._run(ws, session, kind, frame, request_id))
            else:
                raise ProtocolError(f"unknown message type {kind!r} (known: health, metadata, reset, observe, infer)")
        except (ProtocolError, ValueError) as exc:
            await self._send(ws, protocol.error_message(BAD_REQUEST, str(exc), request_id))
        except Exception as exc:  # a bug: tell the client, log it, keep the session
            log.exception("session %d: failed to handle a message", session.id)
            await self._send(ws, protocol.error_message(INTERNAL, f"{type(exc).__name__}: {exc}", request_id))

    def _check_same_size(self, session: Session, shape: tuple[int, ...]) -> None:
        """The frames of one history are stacked: an image size change needs a reset first."""
        if not session.agent.history:
            return
        size = self.camera.output_size(shape[0], shape[1])
        before = session.agent.history[-1]["image"].shape[:2]
        if tuple(size) != tuple(before):
            raise ValueError(
                f"obs 'image': {shape[0]}x{shape[1]} gives {size[0]}x{size[1]} after the camera pipeline, but this "
                f"episode's frames are {before[0]}x{before[1]}; reset() before changing the image size"
            )

    async def _run(
        self, ws: ServerConnection, session: Session, kind: str, frame: dict[str, np.ndarray], request_id: Any
    ) -> None:
        submitted = time.perf_counter()

        def job() -> tuple[np.ndarray | None, float, float] | None:
            if session.closed:
                return None  # nobody to answer
            start = time.perf_counter()
            camera_frame = dict(frame, image=self.camera(frame["image"]))
            if kind == "observe":
                session.agent.observe(camera_frame)
                action = None
            else:
                action = session.agent.act(camera_frame)
            return action, (start - submitted) * 1e3, (time.perf_counter() - start) * 1e3

        try:
            try:
                result = await asyncio.get_running_loop().run_in_executor(self._worker, job)
            except Exception as exc:  # a failure inside the model: report it, keep serving
                log.exception("session %d: %s failed", session.id, kind)
                reply = protocol.error_message(INTERNAL, f"{kind} failed: {type(exc).__name__}: {exc}", request_id)
            else:
                if result is None:
                    return
                action, queue_ms, inference_ms = result
                if action is None:
                    reply = {"type": "observed", "id": request_id}
                else:
                    self.requests_served += 1
                    reply = {
                        "type": "action",
                        "id": request_id,
                        "action": action,
                        "queue_ms": queue_ms,
                        "inference_ms": inference_ms,
                    }
        finally:
            session.pending = None
            self._jobs -= 1
        await self._send(ws, reply)

    @staticmethod
    async def _send(ws: ServerConnection, message: dict[str, Any]) -> None:
        try:
            await ws.send(protocol.pack(message))
        except ConnectionClosed:
            pass  # the client went away mid-request; its session is cleaned up by _handle

    # ----- descriptions --------------------------------------------------------------------
    def health(self) -> dict[str, Any]:
        return {
            "status": "ok",
            "policy": self.policy.name,
            "sessions": len(self.sessions),
            "max_sessions": self.max_sessions,
            "requests_served": self.requests_served,
            "uptime_s": time.monotonic() - self._started,
        }

    def metadata(self) -> dict[str, Any]:
        """What a robot needs to talk to this policy (JSON-able)."""
        config = self.policy.config
        _, h, w = config.image_shape
        floats = ["float32", "float64"]
        observation = {"image": {"shape": ["H", "W", 3], "dtype": ["uint8"]}}
        observation.update({key: {"shape": list(shape), "dtype": floats} for key, shape in OBS_KEYS.items()})
        if self.camera.crop is not None:
            observation["image"]["min_size"] = [self.camera.crop, self.camera.crop]
        elif self.camera.resize is None:
            observation["image"]["min_size"] = [h, w]
        return {
            "protocol": protocol.PROTOCOL_VERSION,
            "policy": self.policy.name,
            "n_obs_steps": config.n_obs_steps,
            "n_action_steps": config.n_action_steps,
            "horizon": config.horizon,
            "observation": observation,
            "action": {
                "shape": [config.n_action_steps, 10],
                "dtype": "float32",
                "absolute": True,
                "frame": "world",
                "layout": {
                    "position": [POSITION.start, POSITION.stop],
                    "rot6d": [ROT6D.start, ROT6D.stop],
                    "gripper": [GRIPPER.start, GRIPPER.stop],
                },
                "rotation": "first two columns of the gripper rotation matrix; orthonormalise by Gram-Schmidt",
                "timing": "action i is for control step t + i, t = the step of the last observation",
            },
            "image_preprocessing": {
                "camera": self.camera.to_dict(),
                "policy_image_shape": list(config.image_shape),
                "then": f"centre crop to {h}x{w} by the policy, scaled to [0, 1]",
            },
            "deterministic_sampling": takes_generator(self.policy),
            "model_per_session": self.per_session_model,
            "max_payload": self.max_payload,
            "max_sessions": self.max_sessions,
            "device": str(self.device),
            "checkpoint_metadata": self.checkpoint_metadata,
        }


def load_camera(checkpoint: str | os.PathLike, payload: dict[str, Any] | None = None) -> CameraPipeline:
    """The camera pipeline stored in a checkpoint's metadata (identity when none is stored)."""
    payload = read_checkpoint(checkpoint) if payload is None else payload
    return CameraPipeline.from_metadata(payload.get("metadata"), where=os.path.join(checkpoint, CONFIG_FILE))


def tls_context(cert: str | os.PathLike, key: str | os.PathLike) -> ssl.SSLContext:
    """Server-side TLS from a PEM certificate (chain) and its private key; ConfigError naming the file."""
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    try:
        context.load_cert_chain(str(cert), str(key))
    except FileNotFoundError as exc:
        raise ConfigError(f"{exc.filename or cert}: TLS certificate or key file not found") from None
    except ssl.SSLError as exc:
        raise ConfigError(
            f"{cert} / {key}: not a matching PEM certificate and private key ({exc.reason or exc})"
        ) from None
    return context


def server_from_checkpoint(checkpoint: str | os.PathLike, device: str = "cpu", **kwargs: Any) -> PolicyServer:
    """Load a checkpoint (policy + camera pipeline) once and wrap it in a :class:`PolicyServer`."""
    payload = read_checkpoint(checkpoint)
    camera = load_camera(checkpoint, payload)
    policy = load_policy(checkpoint, map_location=device)
    return PolicyServer(policy, camera=camera, device=device, checkpoint_metadata=payload.get("metadata", {}), **kwargs)


class ServerThread:
    """Runs a :class:`PolicyServer` on its own event loop in a background thread (tests, benchmarks,
    the simulated closed loop). ``with ServerThread(server) as st: PolicyClient(st.url)``."""

    def __init__(self, server: PolicyServer):
        self.server = server
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="isp-serve-loop", daemon=True)

    @property
    def url(self) -> str:
        return self.server.url

    def call(self, fn, *args):
        """Run ``fn(*args)`` on the server's loop and return its result (inspect state safely)."""

        async def wrapper():
            return fn(*args)

        return asyncio.run_coroutine_threadsafe(wrapper(), self._loop).result(timeout=10)

    def start(self) -> ServerThread:
        self._thread.start()
        asyncio.run_coroutine_threadsafe(self.server.start(), self._loop).result(timeout=30)
        return self

    def stop(self) -> None:
        if not self._thread.is_alive():
            return
        asyncio.run_coroutine_threadsafe(self.server.close(), self._loop).result(timeout=30)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=30)
        self._loop.close()

    def __enter__(self) -> ServerThread:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
