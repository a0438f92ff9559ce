"""Robot-side client of ``isp serve``: ``from isp.client import PolicyClient``."""

from isp.serve.client import Latency, PolicyClient
from isp.serve.executor import ChunkExecutor
from isp.serve.protocol import ProtocolError, RemoteError, ServeConnectionError
from isp.serve.remote_agent import RemoteAgent

__all__ = [
    "ChunkExecutor",
    "Latency",
    "PolicyClient",
    "ProtocolError",
    "RemoteAgent",
    "RemoteError",
    "ServeConnectionError",
]
