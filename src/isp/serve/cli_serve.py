"""``isp serve``: load a checkpoint once and serve it to robots over WebSocket (see isp.serve.server)."""

from __future__ import annotations

import argparse
import asyncio
import os
import signal

import torch

from isp.errors import ConfigError
from isp.serve.server import (
    DEFAULT_MAX_PAYLOAD,
    DEFAULT_MAX_SESSIONS,
    PolicyServer,
    is_loopback,
    server_from_checkpoint,
    tls_context,
)

TOKEN_ENV = "ISP_SERVE_TOKEN"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True, help="checkpoint directory written by save_pretrained")
    parser.add_argument(
        "--host", default="127.0.0.1", help="address to bind (default 127.0.0.1; any other address needs --token)"
    )
    parser.add_argument(
        "--port", type=int, default=8765, help="TCP port (default 8765; 0: any free port, printed at start-up)"
    )
    parser.add_argument("--device", default="cpu", help="torch device for inference: cpu (default), cuda, cuda:1, ...")
    parser.add_argument("--token", default=None, help=f"shared secret clients must send (default: ${TOKEN_ENV})")
    parser.add_argument(
        "--max-payload",
        type=int,
        default=DEFAULT_MAX_PAYLOAD,
        help=f"largest accepted message in bytes (default {DEFAULT_MAX_PAYLOAD})",
    )
    parser.add_argument(
        "--max-sessions",
        type=int,
        default=DEFAULT_MAX_SESSIONS,
        help=f"most robot connections at once (default {DEFAULT_MAX_SESSIONS})",
    )
    parser.add_argument("--tls-cert", default=None, help="PEM certificate: serve wss:// (needs --tls-key)")
    parser.add_argument("--tls-key", default=None, help="PEM private key of --tls-cert")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")


def check_device(device: str) -> str:
    """``device`` if torch can run on it here, else ConfigError."""
    try:
        parsed = torch.device(device)
    except RuntimeError:
        raise ConfigError(f"--device {device!r}: not a torch device (cpu, cuda, cuda:1, ...)") from None
    if parsed.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(f"--device {device}: CUDA is not available on this machine")
        if parsed.index is not None and parsed.index >= torch.cuda.device_count():
            raise ConfigError(f"--device {device}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    elif parsed.type != "cpu":
        raise ConfigError(f"--device {device}: only cpu and cuda are supported")
    return device


def build_server(args: argparse.Namespace) -> PolicyServer:
    """The server of the parsed command line; every problem is an ISPError naming the file."""
    device = check_device(str(args.device))
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    if bool(args.tls_cert) != bool(args.tls_key):
        raise ConfigError("--tls-cert and --tls-key go together")
    ssl_context = tls_context(args.tls_cert, args.tls_key) if args.tls_cert else None
    return server_from_checkpoint(
        args.checkpoint,
        ssl_context=ssl_context,
        host=args.host,
        port=args.port,
        token=args.token or os.environ.get(TOKEN_ENV) or None,
        max_payload=args.max_payload,
        max_sessions=args.max_sessions,
        device=device,
    )


async def _serve(server: PolicyServer, checkpoint: str) -> None:
    try:
        await server.start()
    except OSError as exc:
        raise ConfigError(f"cannot listen on {server.host}:{server.port}: {exc.strerror or exc}") from None
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    url = server.url
    health = url.replace("ws", "http", 1) + "/health"
    print(f"isp serve: {server.policy.name} from {checkpoint} on {url} (health: {health})", flush=True)
    if server.ssl_context is None and not is_loopback(server.host):
        print(
            "isp serve: warning: no TLS, the token travels in clear; use --tls-cert/--tls-key or an SSH tunnel",
            flush=True,
        )
    try:
        await stop.wait()
    finally:
        await server.close()
    print("isp serve: stopped", flush=True)


def run(args: argparse.Namespace) -> int:
    asyncio.run(_serve(build_server(args), args.checkpoint))
    return 0
