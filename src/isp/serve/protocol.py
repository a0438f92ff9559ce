"""Wire format of the policy server: msgpack maps over WebSocket binary messages, never pickle.

A numpy array travels as ``{"__ndarray__": True, "dtype": "<f4", "shape": [..], "data": <raw bytes>}``
(C order, explicit byte order), decoded with ``np.frombuffer`` after the dtype is checked against
an allow-list and the byte count against the shape.

Requests (client -> server), each a map with ``"type"`` and an optional integer ``"id"`` echoed
in the reply:

* ``{"type": "health"}`` -> ``{"type": "health", "status": "ok", "sessions": n, ...}``
* ``{"type": "metadata"}`` -> ``{"type": "metadata", "metadata": {...}}``
* ``{"type": "reset", "seed": int | None}`` -> ``{"type": "reset"}``: clears this session's
  observation history; a seed makes the session's sampling deterministic.
* ``{"type": "observe", "obs": frame}`` -> ``{"type": "observed"}``: appends a frame to the
  history without inference.
* ``{"type": "infer", "obs": frame}`` -> ``{"type": "action", "action": (k, 10) array,
  "inference_ms": float, "queue_ms": float}``

A *frame* is one robot observation: ``image`` (H, W, 3) uint8 (raw camera frame), ``eef_pos`` (3,),
``eef_quat`` (4,) xyzw and ``gripper_qpos`` (2,) as float32/float64 arrays.

Any failure is answered with ``{"type": "error", "code": <code>, "message": <one line>}``; the
connection stays open except for ``payload_too_large`` (the WebSocket layer closes it with 1009).
"""

from __future__ import annotations

import math
from typing import Any

import msgpack
import numpy as np

from isp.errors import ISPError

PROTOCOL_VERSION = 1
ARRAY_TAG = "__ndarray__"
# dtypes a client may send (little-endian or byte-order free); anything else is refused.
ALLOWED_DTYPES = frozenset({"|u1", "<f4", "<f8", "<i4", "<i8", "|b1"})
MAX_NDIM = 8

# error codes
BAD_REQUEST = "bad_request"
BUSY = "busy"
INTERNAL = "internal"


class ProtocolError(ISPError):
    """A message that does not follow the wire format (names the key and what was wrong)."""


class ServeConnectionError(ISPError):
    """The server could not be reached, refused the connection, closed it or did not answer in time."""


class RemoteError(ISPError):
    """An error answered by the server; ``code`` is one of the module's error codes."""

    def __init__(self, code: str, message: str):
        super().__init__(f"server error ({code}): {message}")
        self.code = code


def encode_array(array: np.ndarray) -> dict[str, Any]:
    array = np.ascontiguousarray(array)
    dtype = array.dtype.newbyteorder("<") if array.dtype.byteorder == ">" else array.dtype
    return {
        ARRAY_TAG: True,
        "dtype": dtype.str,
        "shape": list(array.shape),
        "data": array.astype(dtype, copy=False).tobytes(),
    }


def decode_array(obj: Any, key: str) -> np.ndarray:
    """The array of an encoded map, checked: dtype allowed, shape valid, byte count matching."""
    if not isinstance(obj, dict) or obj.get(ARRAY_TAG) is not True:
        raise ProtocolError(f"{key!r}: expected an encoded array, got {type(obj).__name__}")
    dtype, shape, data = obj.get("dtype"), obj.get("shape"), obj.get("data")
    if dtype not in ALLOWED_DTYPES:
        raise ProtocolError(f"{key!r}: dtype {dtype!r} is not allowed (allowed: {', '.join(sorted(ALLOWED_DTYPES))})")
    if (
        not isinstance(shape, list)
        or len(shape) > MAX_NDIM
        or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape)
    ):
        raise ProtocolError(f"{key!r}: shape must be a list of at most {MAX_NDIM} non-negative integers, got {shape!r}")
    if not isinstance(data, bytes):
        raise ProtocolError(f"{key!r}: 'data' must be raw bytes, got {type(data).__name__}")
    dt = np.dtype(dtype)
    expected = math.prod(shape) * dt.itemsize  # Python ints: no overflow on absurd shapes
    if len(data) != expected:
        raise ProtocolError(
            f"{key!r}: {len(data)} bytes do not match shape {tuple(shape)} of {dt.name} ({expected} bytes)"
        )
    return np.frombuffer(data, dtype=dt).reshape(shape)


def _encode_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return encode_array(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__} (only numpy arrays, numbers, strings, lists and dicts)")


def pack(message: dict[str, Any]) -> bytes:
    """msgpack bytes of a message; numpy arrays become encoded-array maps."""
    return msgpack.packb(message, default=_encode_default, use_bin_type=True)


def unpack(payload: bytes | str) -> dict[str, Any]:
    """A message map (arrays still encoded), or ProtocolError."""
    if isinstance(payload, str):
        raise ProtocolError("expected a binary msgpack message, got a text frame")
    try:
        message = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several types for garbled input
        raise ProtocolError(f"message is not valid msgpack ({type(exc).__name__}: {exc})") from None
    if not isinstance(message, dict) or not isinstance(message.get("type"), str):
        raise ProtocolError("message must be a map with a string 'type'")
    return message


def decode_frame(obj: Any, expected_keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    """A frame map of encoded arrays -> numpy arrays; exactly ``expected_keys``, no more, no fewer."""
    if not isinstance(obj, dict):
        raise ProtocolError(f"'obs' must be a map of arrays, got {type(obj).__name__}")
    missing = [k for k in expected_keys if k not in obj]
    unknown = sorted(str(k) for k in obj if k not in expected_keys)
    if missing or unknown:
        raise ProtocolError(
            f"'obs' keys: missing {missing}, unexpected {unknown}; expected exactly {list(expected_keys)}"
        )
    return {key: decode_array(obj[key], f"obs.{key}") for key in expected_keys}


def error_message(code: str, message: str, request_id: Any = None) -> dict[str, Any]:
    return {"type": "error", "id": request_id, "code": code, "message": message}
