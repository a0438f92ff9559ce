"""The run directory: its layout, and the rules for starting, refusing and resuming runs.

```
RUN/
  config.json            the RunConfig (policy, data, train), written before training starts
  metrics.jsonl          one JSON record per logged value set (isp.train.metrics)
  tensorboard/           TensorBoard event files
  checkpoints/latest/    policy (EMA weights) + training state, rewritten every checkpoint_every epochs
  checkpoints/best-*/    the top-k evaluated checkpoints by success rate
  videos/epochNNNNN/     evaluation videos
  plots/, report.md      written at every evaluation and at the end
```

A directory that holds a run is never overwritten: starting a run there is refused (resume it
with ``--resume``, or choose another ``--out``), and resuming with a config that differs in
anything but the runtime-only keys is refused too.
"""

from __future__ import annotations

import time
from pathlib import Path

from isp.atomic import atomic_write_text, read_json
from isp.errors import CheckpointError, ConfigError
from isp.train.checkpoint_dirs import LATEST
from isp.train.config import RUNTIME_KEYS, RunConfig

CONFIG_FILE = "config.json"
CHECKPOINTS = "checkpoints"


def default_run_dir(config: RunConfig, root: str | Path = "runs") -> Path:
    """``runs/<policy>-<dataset stem>-<UTC time>``."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    return Path(root) / f"{config.policy}-{Path(str(config.data.path)).stem}-{stamp}"


def read_run_config(run_dir: Path) -> RunConfig:
    path = Path(run_dir) / CONFIG_FILE
    if not path.is_file():
        raise CheckpointError(f"{run_dir}: no {CONFIG_FILE}; not a training run directory")
    payload = read_json(path, CheckpointError)
    try:
        return RunConfig.from_dict(payload, source=str(path))
    except ConfigError as exc:
        raise CheckpointError(str(exc)) from None


def check_new_run_dir(run_dir: Path, config: RunConfig) -> None:
    """Refuse a directory that holds a run (the same or another) or anything else; writes nothing."""
    run_dir = Path(run_dir)
    if (run_dir / CONFIG_FILE).exists():
        old = read_run_config(run_dir)
        diffs = old.differences(config)
        if diffs:
            shown = "; ".join(diffs[:4]) + (f"; ... ({len(diffs)} differences)" if len(diffs) > 4 else "")
            raise ConfigError(f"{run_dir} already holds a different run ({shown}); choose another --out")
        raise ConfigError(
            f"{run_dir} already holds this run; continue it with --resume {run_dir} or choose another --out"
        )
    if run_dir.exists() and (not run_dir.is_dir() or any(run_dir.iterdir())):
        raise ConfigError(f"{run_dir} exists and is not an empty directory (and holds no run); choose another --out")


def start_run_dir(run_dir: Path, config: RunConfig) -> None:
    """Create ``run_dir`` for a new run and write its config (after :func:`check_new_run_dir`)."""
    check_new_run_dir(run_dir, config)
    Path(run_dir).mkdir(parents=True, exist_ok=True)
    atomic_write_text(Path(run_dir) / CONFIG_FILE, config.to_json())


def resume_config(run_dir: Path, overrides: RunConfig | None = None) -> RunConfig:
    """The config of the run in ``run_dir``; ``overrides`` (the same run with other runtime-only
    keys) is accepted only if nothing else differs."""
    saved = read_run_config(run_dir)
    if overrides is None:
        return saved
    diffs = saved.differences(overrides)
    if diffs:
        raise ConfigError(
            f"--resume {run_dir}: the run's config cannot change ({'; '.join(diffs[:4])}); only "
            f"train.{', train.'.join(RUNTIME_KEYS)} may differ"
        )
    return overrides


def latest_checkpoint(run_dir: Path) -> Path:
    path = Path(run_dir) / CHECKPOINTS / LATEST
    if not path.is_dir():
        raise CheckpointError(
            f"{run_dir}: no {CHECKPOINTS}/{LATEST}/ checkpoint to resume from (the run was stopped before its first checkpoint: delete {run_dir} to start it again)"
        )
    return path
