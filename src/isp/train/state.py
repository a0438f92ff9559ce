"""Training state as safetensors + JSON (never pickle): optimiser, scheduler, EMA, RNG, counters.

A PyTorch ``state_dict`` is a tree of dicts/lists whose leaves are tensors or JSON scalars.
:func:`flatten_state` splits such a tree into a flat ``{path: tensor}`` dict (for safetensors)
and a JSON skeleton in which every tensor is replaced by ``{"__tensor__": path}``;
:func:`unflatten_state` puts them back together. Integer dict keys (the optimiser's parameter
ids) and tuples survive the round trip through explicit markers.
"""

from __future__ import annotations

import json
import random
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import safetensors.torch
import torch

from isp.atomic import atomic_write_bytes, atomic_write_text
from isp.errors import CheckpointError

STATE_TENSORS = "training_state.safetensors"
STATE_JSON = "training_state.json"
STATE_FORMAT = 1

_TENSOR = "__tensor__"
_TUPLE = "__tuple__"
_INTKEYS = "__intkeys__"


def flatten_state(tree: Any, prefix: str = "") -> tuple[Any, dict[str, torch.Tensor]]:
    """Split ``tree`` into (JSON skeleton, {dotted path: tensor})."""
    tensors: dict[str, torch.Tensor] = {}

    def walk(node: Any, path: str) -> Any:
        if isinstance(node, torch.Tensor):
            if path in tensors:
                raise ValueError(f"state: two tensors map to the same key {path!r}")
            tensors[path] = node.detach().cpu().contiguous()
            return {_TENSOR: path}
        if isinstance(node, dict):
            int_keys = all(isinstance(k, int) for k in node) and bool(node)
            if not int_keys and not all(isinstance(k, str) for k in node):
                raise TypeError(f"state at {path!r}: dict keys must be all str or all int, got {list(node)[:5]}")
            out = {str(k): walk(v, f"{path}.{k}" if path else str(k)) for k, v in node.items()}
            return {_INTKEYS: out} if int_keys else out
        if isinstance(node, tuple):
            return {_TUPLE: [walk(v, f"{path}.{i}") for i, v in enumerate(node)]}
        if isinstance(node, list):
            return [walk(v, f"{path}.{i}") for i, v in enumerate(node)]
        if isinstance(node, np.ndarray):
            return walk(torch.from_numpy(np.ascontiguousarray(node)), path)
        if isinstance(node, (np.integer, np.floating)):
            return node.item()
        if node is None or isinstance(node, (bool, int, float, str)):
            return node
        raise TypeError(f"state at {path!r}: cannot store a {type(node).__name__} without pickle")

    return walk(tree, prefix), tensors


def unflatten_state(skeleton: Any, tensors: dict[str, torch.Tensor]) -> Any:
    """Inverse of :func:`flatten_state`."""
    if isinstance(skeleton, dict):
        if set(skeleton) == {_TENSOR}:
            key = skeleton[_TENSOR]
            if key not in tensors:
                raise KeyError(key)
            return tensors[key]
        if set(skeleton) == {_TUPLE}:
            return tuple(unflatten_state(v, tensors) for v in skeleton[_TUPLE])
        if set(skeleton) == {_INTKEYS}:
            return {int(k): unflatten_state(v, tensors) for k, v in skeleton[_INTKEYS].items()}
        return {k: unflatten_state(v, tensors) for k, v in skeleton.items()}
    if isinstance(skeleton, list):
        return [unflatten_state(v, tensors) for v in skeleton]
    return skeleton


# ----- random number generators ------------------------------------------------------------
def rng_state() -> dict[str, Any]:
    """The global torch (CPU and CUDA), numpy and python RNG states as a flattenable tree."""
    np_state = np.random.get_state()
    py_state = random.getstate()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "name": np_state[0],
            "keys": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "python": {"version": py_state[0], "internal": list(py_state[1]), "gauss_next": py_state[2]},
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = list(torch.cuda.get_rng_state_all())
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what :func:`rng_state` captured (CUDA states only where CUDA is in use)."""
    torch.set_rng_state(state["torch"].to(torch.uint8))
    n = state["numpy"]
    np.random.set_state(
        (n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"])
    )
    p = state["python"]
    random.setstate((p["version"], tuple(p["internal"]), p["gauss_next"]))
    if "cuda" in state and torch.cuda.is_available():
        cuda_states = state["cuda"]
        if len(cuda_states) == torch.cuda.device_count():
            torch.cuda.set_rng_state_all([s.to(torch.uint8) for s in cuda_states])


@contextmanager
def preserved_rng() -> Iterator[None]:
    """Run the block, then put the global RNG states back: what it draws leaves the caller's random
    stream where it was."""
    saved = rng_state()
    try:
        yield
    finally:
        set_rng_state(saved)


# ----- files ---------------------------------------------------------------------------------
def save_state(directory: str | Path, state: dict[str, Any]) -> None:
    """Write ``state`` as ``training_state.safetensors`` + ``training_state.json`` in ``directory``.

    Each file is written atomically; callers that need the pair to change together write into
    a fresh directory (see :mod:`isp.train.checkpoint_dirs`).
    """
    directory = Path(directory)
    skeleton, tensors = flatten_state(state)
    atomic_write_bytes(directory / STATE_TENSORS, safetensors.torch.save(tensors))
    atomic_write_text(directory / STATE_JSON, json.dumps({"format": STATE_FORMAT, "state": skeleton}, indent=1))


def load_state(directory: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read what :func:`save_state` wrote; :class:`CheckpointError` on missing or corrupted files."""
    directory = Path(directory)
    json_path, tensor_path = directory / STATE_JSON, directory / STATE_TENSORS
    for path in (json_path, tensor_path):
        if not path.is_file():
            raise CheckpointError(f"{directory}: missing {path.name}; not a training checkpoint (it cannot be resumed)")
    try:
        payload = json.loads(json_path.read_text())
        skeleton = payload["state"]
        if payload.get("format") != STATE_FORMAT:
            raise CheckpointError(
                f"{json_path}: training-state format {payload.get('format')!r}, this version reads {STATE_FORMAT}"
            )
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as exc:
        raise CheckpointError(f"{json_path}: corrupted training state ({type(exc).__name__}: {exc})") from None
    try:
        tensors = safetensors.torch.load_file(str(tensor_path), device=str(map_location))
    except Exception as exc:  # noqa: BLE001 - safetensors raises several types for truncated or garbled files
        raise CheckpointError(f"{tensor_path}: corrupted tensors file ({exc})") from None
    try:
        return unflatten_state(skeleton, tensors)
    except KeyError as exc:
        raise CheckpointError(f"{tensor_path}: missing tensor {exc.args[0]!r} named in {json_path.name}") from None
