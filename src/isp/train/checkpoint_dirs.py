"""Checkpoint directories of a run: ``checkpoints/latest`` and the top-k ``checkpoints/best-*``.

A checkpoint directory is a policy directory (``config.json`` + ``model.safetensors`` with the
EMA weights, loadable by :func:`isp.load_policy`) plus the training state that a resumed run
needs (:mod:`isp.train.state`: the raw weights, optimiser, scheduler, EMA, RNG, counters). The
whole directory is replaced in one rename, so a kill at any moment leaves the old or the new
checkpoint, never a mix.
"""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from isp.atomic import atomic_directory
from isp.policies.base import Policy
from isp.train.state import save_state

LATEST = "latest"
BEST_PREFIX = "best-"
_BEST_RE = re.compile(r"^best-epoch(\d+)-success([0-9.]+)$")


def write_checkpoint(directory: Path, deploy_policy: Policy, state: dict[str, Any], metadata: dict[str, Any]) -> Path:
    """Atomically write ``deploy_policy`` (save_pretrained) and the training ``state`` to ``directory``."""
    with atomic_directory(directory) as tmp:
        deploy_policy.save_pretrained(tmp, metadata=metadata)
        save_state(tmp, state)
    return directory


def copy_checkpoint(source: Path, target: Path) -> Path:
    """Atomic copy of a checkpoint directory (used to promote ``latest`` into the top-k)."""
    with atomic_directory(target) as tmp:
        for child in source.iterdir():
            if child.is_file():
                shutil.copy2(child, tmp / child.name)
    return target


@dataclass(frozen=True)
class BestEntry:
    epoch: int  # epochs completed when it was evaluated
    success: float

    @property
    def name(self) -> str:
        return f"{BEST_PREFIX}epoch{self.epoch:05d}-success{self.success:.3f}"


class TopK:
    """Keeps the ``k`` best evaluated checkpoints by success rate (ties: the earlier epoch wins)."""

    def __init__(self, root: Path, k: int, entries: list[dict[str, Any]] | None = None):
        self.root, self.k = root, k
        self.entries = [BestEntry(int(e["epoch"]), float(e["success"])) for e in (entries or [])]

    def to_list(self) -> list[dict[str, Any]]:
        return [{"epoch": e.epoch, "success": e.success, "name": e.name} for e in self.entries]

    def _sorted(self, entries: list[BestEntry]) -> list[BestEntry]:
        return sorted(entries, key=lambda e: (-e.success, e.epoch))

    def would_keep(self, epoch: int, success: float) -> bool:
        if self.k == 0:
            return False
        return BestEntry(epoch, success) in self._sorted([*self.entries, BestEntry(epoch, success)])[: self.k]

    def admit(self, epoch: int, success: float) -> tuple[BestEntry | None, list[BestEntry]]:
        """Rank a new evaluation: (its entry if it made the top k, the entries it displaced)."""
        if not self.would_keep(epoch, success):
            return None, []
        entry = BestEntry(epoch, success)
        ranked = self._sorted([e for e in self.entries if e.epoch != epoch] + [entry])
        self.entries, dropped = ranked[: self.k], ranked[self.k :]
        return entry, dropped

    def materialize(self, entry: BestEntry | None, dropped: list[BestEntry], source: Path) -> None:
        """Copy ``source`` in as ``entry``'s directory and delete the displaced ones."""
        if entry is not None:
            copy_checkpoint(source, self.root / entry.name)
        for old in dropped:
            shutil.rmtree(self.root / old.name, ignore_errors=True)

    def prune(self) -> None:
        """Remove best-* directories not in the list (left by a run killed between copy and delete)."""
        keep = {e.name for e in self.entries}
        if not self.root.is_dir():
            return
        for child in self.root.iterdir():
            if child.is_dir() and _BEST_RE.match(child.name) and child.name not in keep:
                shutil.rmtree(child, ignore_errors=True)

    @property
    def best(self) -> BestEntry | None:
        return self.entries[0] if self.entries else None


def checkpoint_metadata(directory: Path) -> dict[str, Any]:
    """The ``metadata`` a checkpoint's config.json carries (epoch, step, run info)."""
    return json.loads((directory / "config.json").read_text()).get("metadata", {})
