"""Run logs: ``metrics.jsonl`` (one JSON object per line), TensorBoard, optionally W&B.

Every record has ``kind`` ("train", "epoch", "eval", "action_error"), ``step`` (optimiser steps
done), ``epoch`` and ``time`` (seconds since the run started, summed over resumptions) plus its
values (``train/loss``, ``lr``, ``val/loss``, ``eval/success_rate``, ...). An "action_error"
record holds ``val/pos_err_mm``, ``val/rot_err_deg``, ``val/gripper_acc``, the same three under
``train_windows/`` and ``windows`` (how many windows of each set were compared). On resume the
records past the checkpoint's step are dropped, so the log matches the weights.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from isp.atomic import atomic_write_text
from isp.errors import ConfigError, ISPError

METRICS_FILE = "metrics.jsonl"
TENSORBOARD_DIR = "tensorboard"


def read_metrics(run_dir: Path) -> list[dict[str, Any]]:
    """All records of ``metrics.jsonl``.

    A malformed last line is skipped: a run killed mid-write tears only the line it was writing
    (a resume drops it). A malformed line before it is corruption, and a report, study table or
    resume built over it would silently lose a record (a resume rewrites the file without it):
    ISPError naming the file and line.
    """
    path = Path(run_dir) / METRICS_FILE
    if not path.is_file():
        return []
    lines = [(number, line.strip()) for number, line in enumerate(path.read_text().splitlines(), 1) if line.strip()]
    records = []
    for index, (number, line) in enumerate(lines):
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError as exc:
            if index == len(lines) - 1:
                continue
            raise ISPError(
                f"{path}: line {number} is not a JSON record ({exc.msg}); only the last line may be torn"
            ) from None
    return records


def truncate_metrics(run_dir: Path, step: int, epoch: int) -> None:
    """Keep the records written up to the checkpoint at (``step``, ``epoch``): what a resume replays is dropped."""
    records = [r for r in read_metrics(run_dir) if r.get("step", 0) <= step and r.get("epoch", 0) < epoch]
    atomic_write_text(Path(run_dir) / METRICS_FILE, "".join(json.dumps(r) + "\n" for r in records))


class MetricsLogger:
    """Appends to ``metrics.jsonl`` and mirrors scalars to TensorBoard (and W&B when asked)."""

    def __init__(
        self,
        run_dir: Path,
        resume_step: int | None = None,
        wandb: bool = False,
        run_name: str | None = None,
        config: dict[str, Any] | None = None,
    ):
        from torch.utils.tensorboard import SummaryWriter

        self.run_dir = Path(run_dir)
        self._file = open(self.run_dir / METRICS_FILE, "a", encoding="utf-8")  # noqa: SIM115 - open for the run, closed in close()
        self._tb = SummaryWriter(str(self.run_dir / TENSORBOARD_DIR), purge_step=resume_step)
        self._wandb = None
        if wandb:
            try:
                import wandb as wandb_module
            except ImportError:
                raise ConfigError("train.wandb=true needs the wandb package: pip install 'isp[wandb]'") from None
            self._wandb = wandb_module.init(
                project=os.environ.get("WANDB_PROJECT", "isp"),
                name=run_name,
                config=config,
                dir=str(self.run_dir),
                resume="allow",
            )

    def log(self, kind: str, step: int, epoch: int, time: float, values: dict[str, Any]) -> None:
        record = {"kind": kind, "step": step, "epoch": epoch, "time": round(time, 3), **values}
        self._file.write(json.dumps(record) + "\n")
        self._file.flush()
        for key, value in values.items():
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                self._tb.add_scalar(key, value, step)
        if self._wandb is not None:
            self._wandb.log({k: v for k, v in values.items() if isinstance(v, (int, float))}, step=step)

    def flush(self) -> None:
        self._file.flush()
        self._tb.flush()

    def close(self) -> None:
        self._file.close()
        self._tb.close()
        if self._wandb is not None:
            self._wandb.finish()
