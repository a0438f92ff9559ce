"""A learning study: a grid of method x task x demos x seed, each cell a normal training run.

```
OUT/
  study.json                 the StudySpec (a re-run must match it, except workers, device, frame_rotations)
  data/<task>_<S>px.hdf5     scripted-expert demos per task, max(demos) of them (cells use the first N)
  cells/<cell>/              an ``isp train`` run directory per cell (+ study_cell.json once it is done)
  cells/<cell>/frame_rotations/<spec>.json   its best checkpoint evaluated in each rotated frame
  cells/.<cell>.lock         held by the process that works on the cell (pid and host inside)
  .study.lock                held by the study's driver: one driver per folder
  results.jsonl, results.md  one record per finished cell; the table of max-over-training success
  success_vs_demos.png, success_vs_time.png, learning_curves.png
```

Every cell trains under the same budget: a step count (``steps``), a wall time (``minutes``) or,
with neither, the paper's 60000 / demos epochs (``train.epochs`` unset); each cell is evaluated in simulation every ``eval_every`` epochs (None: the paper's 1000 / demos) on the
same ``episodes`` fixed seeds (``train.eval_seed``, 100000 by default, and on). The study's figure per cell is the maximum
success over those evaluations, as in the paper. Stopping the study at any moment is safe: a
re-run skips finished cells, resumes a cell from its last checkpoint (a wall-time cell with what is
left of its budget) and restarts a cell that was stopped before its first checkpoint.

With ``frame_rotations``, a finished cell's best checkpoint (the one saved at its max-over-training
evaluation) is evaluated again on the same episode seeds, once per rotation of the robot's world
frame (``isp eval --frame-rotation SPEC``). Each result is its own file, written atomically as it
completes, so a re-run evaluates only the rotations whose file is missing; the rotations may change
between sessions (the missing ones of finished cells are then evaluated).

A cell's work is one job, :func:`run_cell` (train, resume or restart it, mark it done, evaluate its
missing rotations, return its record), whichever process runs it: :func:`run_study` runs the jobs
one after another in this process, :func:`isp.train.study_ray.run_study_ray` as Ray tasks across a
cluster. Both generate a task's demos with :func:`generate_task_data` before its cells, and only the
driver writes ``results.jsonl`` and the report (:func:`write_results`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import fcntl
import fnmatch
import json
import os
import shutil
import socket
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from isp.atomic import atomic_write_text, read_json
from isp.errors import CheckpointError, ConfigError, ISPError
from isp.train.metrics import read_metrics

SPEC_FILE = "study.json"
CELL_DONE = "study_cell.json"
RESULTS = "results.jsonl"
#: the driver's lock file in the study folder
STUDY_LOCK = ".study.lock"
#: how long a cell's job waits for the cell's lock (an earlier attempt that is being torn down)
CELL_LOCK_WAIT_S = 600.0
#: the folder of a cell's rotated-frame evaluations
FRAME_ROTATIONS = "frame_rotations"
#: the preset name that stands for a policy's defaults (the paper's sizes)
PAPER = "paper"
#: keys of the spec that may change between sessions of one study
RUNTIME_FIELDS = ("workers", "device", "frame_rotations")


@dataclass(frozen=True)
class StudySpec:
    """The grid and the budget of a study.

    methods: ``policy`` or ``policy:preset`` names (``preset`` when no preset is named); the preset
    ``paper`` (or ``preset=None``) is the policy's defaults, the paper's sizes.
    steps / minutes: the training budget of every cell: optimiser steps or wall minutes (at most one;
        neither = the paper's epoch count, 60000 / demos).
    overrides: ``KEY=VALUE`` config overrides for every cell (``train.lr``, ``policy.lmax``, ...).
    frame_rotations: rotation specs as ``isp eval --frame-rotation`` takes them (``z:45``,
        ``x:90,y:90``, ...): each finished cell's best checkpoint is also evaluated in each rotated frame.
    """

    methods: tuple[str, ...]
    tasks: tuple[str, ...]
    demos: tuple[int, ...]
    seeds: tuple[int, ...] = (0, 1, 2)
    preset: str | None = "small"
    image_size: int = 48
    steps: int | None = None
    minutes: float | None = None
    eval_every: int | None = None
    episodes: int = 50
    eval_horizon: int | None = None
    workers: int = 2
    device: str = "cpu"
    overrides: dict[str, str] = field(default_factory=dict)
    frame_rotations: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not (self.methods and self.tasks and self.demos and self.seeds):
            raise ConfigError("a study needs at least one method, task, demo count and seed")
        if self.steps is not None and self.minutes is not None:
            raise ConfigError("give the study's budget as at most one of steps and minutes")
        if (self.steps is not None and self.steps < 1) or (self.minutes is not None and not self.minutes > 0):
            raise ConfigError(f"the budget must be positive, got steps={self.steps}, minutes={self.minutes}")
        if min(self.demos) < 2:
            raise ConfigError(f"every demo count must be >= 2 (one demo is held out for validation), got {self.demos}")
        if self.episodes < 1 or self.workers < 1:
            raise ConfigError("episodes and workers must be at least 1")
        for key in self.overrides:
            if key.split(".")[0] not in ("policy", "data", "train"):
                raise ConfigError(f"study override {key!r}: expected policy.KEY, data.KEY or train.KEY")
        _check_frame_rotations(self.frame_rotations)
        if self.frame_rotations and self.overrides.get("train.top_k", "").strip() == "0":
            raise ConfigError("frame_rotations evaluate each cell's best checkpoint, which train.top_k=0 does not keep")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, payload: dict[str, Any]) -> StudySpec:
        """The spec of a ``study.json``-style dict; keys starting with ``_`` (comments) are ignored."""
        payload = {k: v for k, v in payload.items() if not k.startswith("_")}
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(payload) - known)
        if unknown:
            raise ConfigError(f"{SPEC_FILE}: unknown key(s) {unknown}")
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in payload.items()}
        return cls(**values)

    def differences(self, other: StudySpec) -> list[str]:
        mine, theirs = self.to_dict(), other.to_dict()
        return [f"{k}: {mine[k]!r} -> {theirs[k]!r}" for k in mine if k not in RUNTIME_FIELDS and mine[k] != theirs[k]]


def _check_frame_rotations(specs: tuple[str, ...]) -> None:
    """Every spec parses (as ``isp eval --frame-rotation`` parses it); none repeats."""
    from isp.policies.frame_rotation import canonical_rotation, parse_frame_rotation

    if isinstance(specs, str) or not all(isinstance(text, str) for text in specs):
        raise ConfigError(f"frame_rotations: expected a list of rotation specs (strings), got {specs!r}")
    seen: set[str] = set()
    for text in specs:
        parse_frame_rotation(text)
        if canonical_rotation(text) in seen:
            raise ConfigError(f"frame rotation {text!r} is given twice")
        seen.add(canonical_rotation(text))


@dataclass(frozen=True)
class Cell:
    task: str
    demos: int
    policy: str
    preset: str | None
    seed: int

    @property
    def method(self) -> str:
        return f"{self.policy}:{self.preset or PAPER}"

    @property
    def name(self) -> str:
        return f"{self.task}-{self.demos}d-{self.method.replace(':', '-')}-s{self.seed}"


def cells(spec: StudySpec) -> list[Cell]:
    """Every cell, task-major (one task's data serves a block of cells), then demos, method, seed."""
    out = []
    for task in spec.tasks:
        for demos in spec.demos:
            for method in spec.methods:
                policy, _, preset = method.partition(":")
                preset = preset or spec.preset
                for seed in spec.seeds:
                    out.append(Cell(task, demos, policy, None if preset == PAPER else preset, seed))
    return out


def select_cells(grid: list[Cell], patterns: tuple[str, ...]) -> list[Cell]:
    """The cells of ``grid`` whose name matches any of the shell-style ``patterns`` (all of them when
    there are none), in grid order; a pattern that matches no cell is an error, not an empty study."""
    if not patterns:
        return grid
    for pattern in patterns:
        if not any(fnmatch.fnmatchcase(cell.name, pattern) for cell in grid):
            raise ConfigError(
                f"--only {pattern!r} matches none of the study's {len(grid)} cells "
                f"(they are named like {grid[0].name!r})"
            )
    return [cell for cell in grid if any(fnmatch.fnmatchcase(cell.name, p) for p in patterns)]


def dataset_path(out: Path, spec: StudySpec, task: str) -> Path:
    return out / "data" / f"{task}_{spec.image_size}px.hdf5"


def cell_dir(out: Path, cell: Cell) -> Path:
    """The cell's ``isp train`` run directory."""
    return Path(out) / "cells" / cell.name


def is_done(out: Path, cell: Cell) -> bool:
    """Whether the cell's training is over (its ``study_cell.json`` is written)."""
    return (cell_dir(out, cell) / CELL_DONE).is_file()


def generate_task_data(spec: StudySpec, out: Path, task: str) -> None:
    """The task's demos for every cell of it (the largest demo count), generated or completed; a
    finished file is left as it is. The file depends on the task, count and image size alone, not
    on the number of workers."""
    from isp.sim.generate import generate

    generate(
        task,
        max(spec.demos),
        dataset_path(Path(out), spec, task),
        workers=spec.workers,
        image_size=spec.image_size,
        progress=False,
    )


def cell_overrides(spec: StudySpec, cell: Cell, minutes_left: float | None) -> dict[str, str]:
    """The cell's config overrides: seed, budget, evaluation; the study's own overrides on top."""
    over = {
        "train.seed": str(cell.seed),
        "train.device": spec.device,
        "train.progress": "false",
        "train.n_eval_episodes": str(spec.episodes),
        "train.eval_workers": str(spec.workers),
    }
    if spec.eval_every is not None:
        over["train.rollout_every"] = str(spec.eval_every)
    if spec.eval_horizon is not None:
        over["train.eval_horizon"] = str(spec.eval_horizon)
    if spec.steps is not None:
        over.update({"train.max_steps": str(spec.steps), "train.epochs": "1000000"})
    elif minutes_left is not None:
        over.update({"train.time_limit_min": f"{minutes_left:.4f}", "train.epochs": "1000000"})
    over.update(spec.overrides)
    return over


def _latest_state(run_dir: Path) -> dict[str, Any] | None:
    path = run_dir / "checkpoints" / "latest" / "training_state.json"
    return read_json(path, ConfigError)["state"] if path.is_file() else None


def best_checkpoint(run_dir: Path, step: int) -> Path | None:
    """The checkpoint a run kept from step ``step`` (a top-k ``best-*`` one, else ``latest``), or None."""
    from isp.train.checkpoint_dirs import BEST_PREFIX, LATEST, checkpoint_metadata
    from isp.train.rundir import CHECKPOINTS, CONFIG_FILE

    root = run_dir / CHECKPOINTS
    for path in [*sorted(root.glob(BEST_PREFIX + "*")), root / LATEST]:
        if (path / CONFIG_FILE).is_file() and checkpoint_metadata(path).get("step") == step:
            return path
    return None


def cell_result(cell: Cell, run_dir: Path) -> dict[str, Any]:
    """The study record of a finished cell, from its ``metrics.jsonl``: max-over-training success
    (and when it came, and the name of the checkpoint saved then), the last evaluation, the wall
    time, every evaluation as ``[wall s, step, success]`` and every open-loop action error as
    ``[wall s, step, val mm, train-windows mm]`` (None where the run had no such windows)."""
    records = read_metrics(run_dir)
    evals = [r for r in records if r.get("kind") == "eval"]
    errors = [r for r in records if r.get("kind") == "action_error"]
    best = max(evals, key=lambda r: r["eval/success_rate"], default=None)
    kept = None if best is None else best_checkpoint(run_dir, best["step"])
    return {
        "cell": cell.name,
        "task": cell.task,
        "demos": cell.demos,
        "method": cell.method,
        "seed": cell.seed,
        "steps": max((r.get("step", 0) for r in records), default=0),
        "wall_s": round(max((r.get("time", 0.0) for r in records), default=0.0), 1),
        "best_success": None if best is None else best["eval/success_rate"],
        "best_step": None if best is None else best["step"],
        "best_checkpoint": None if kept is None else kept.name,
        "final_success": evals[-1]["eval/success_rate"] if evals else None,
        "evals": [[round(r["time"], 1), r["step"], r["eval/success_rate"]] for r in evals],
        "val_pos_err_mm": errors[-1].get("val/pos_err_mm") if errors else None,
        "action_errors": [
            [round(r["time"], 1), r["step"], r.get("val/pos_err_mm"), r.get("train_windows/pos_err_mm")] for r in errors
        ],
    }


def frame_rotation_path(run_dir: Path, text: str) -> Path:
    """The file of a cell's evaluation in the frame rotated by ``text`` (one file per rotation spec)."""
    from isp.policies.frame_rotation import rotation_file_name

    return run_dir / FRAME_ROTATIONS / (rotation_file_name(text) + ".json")


def frame_rotation_successes(
    spec: StudySpec, run_dir: Path, record: dict[str, Any], say: Callable[[str], None]
) -> dict[str, float | None]:
    """Success of a finished cell's best checkpoint (``record``'s) in each of ``spec.frame_rotations``,
    on the cell's own evaluation episodes: read from :func:`frame_rotation_path`, or evaluated there
    first (an :func:`isp.train.checkpoint_eval.write_results` file); None for a cell never evaluated."""
    if not spec.frame_rotations or record["best_step"] is None:
        return dict.fromkeys(spec.frame_rotations)
    if record["best_checkpoint"] is None:
        raise CheckpointError(
            f"{run_dir}: the checkpoint of its best evaluation (step {record['best_step']}) "
            "was not kept; the frame rotations need it"
        )
    from isp.policies.frame_rotation import parse_frame_rotation
    from isp.train.checkpoint_dirs import checkpoint_metadata
    from isp.train.checkpoint_eval import evaluate_checkpoint, write_results
    from isp.train.rundir import CHECKPOINTS, CONFIG_FILE

    checkpoint = run_dir / CHECKPOINTS / record["best_checkpoint"]
    if any(not frame_rotation_path(run_dir, text).is_file() for text in spec.frame_rotations):
        metadata = checkpoint_metadata(checkpoint)
        train = read_json(run_dir / CONFIG_FILE, ConfigError)["train"]
    successes: dict[str, float | None] = {}
    for text in spec.frame_rotations:
        path = frame_rotation_path(run_dir, text)
        if not path.is_file():
            say(f"{checkpoint.name} in the frame rotated by {text}")
            summary = evaluate_checkpoint(
                checkpoint,
                metadata["task"],
                train["n_eval_episodes"],
                workers=spec.workers,
                device=spec.device,
                frame_rotation=parse_frame_rotation(text),
                seed=train["eval_seed"],
                env_kwargs=metadata["eval_env"],
                echo=lambda message: None,
                progress=False,
            )
            write_results(path, {**summary, "frame_rotation_spec": text}, checkpoint)
        successes[text] = read_json(path, ConfigError)["eval/success_rate"]
    return successes


def cell_record(
    spec: StudySpec, out: Path, cell: Cell, say: Callable[[str], None] = lambda message: None
) -> dict[str, Any]:
    """The study record of a finished cell: :func:`cell_result` with its frame-rotation successes
    (the missing rotations evaluated first)."""
    run_dir = cell_dir(out, cell)
    record = cell_result(cell, run_dir)
    record["frame_rotation_success"] = frame_rotation_successes(spec, run_dir, record, say)
    return record


def has_work(spec: StudySpec, out: Path, cell: Cell) -> bool:
    """Whether a job must run for the cell: it is not done, or a rotation of its best checkpoint
    has not been evaluated yet."""
    if not is_done(out, cell):
        return True
    if not spec.frame_rotations:
        return False
    run_dir = cell_dir(out, cell)
    if cell_result(cell, run_dir)["best_step"] is None:
        return False
    return any(not frame_rotation_path(run_dir, text).is_file() for text in spec.frame_rotations)


@contextlib.contextmanager
def file_lock(path: Path, wait_s: float, busy: Callable[[str], str]) -> Iterator[None]:
    """Hold an exclusive POSIX lock on ``path`` (created if missing, never removed) for the block.

    The lock is the process's: it goes when the process ends, however it ends (on NFS, once the
    server notices a lost client). A held lock is retried for ``wait_s`` seconds, then
    :class:`ConfigError` ``busy(holder)`` (``holder``: the pid and host its holder wrote into it)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        deadline = time.monotonic() + wait_s
        while True:
            try:
                fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except OSError as exc:
                if exc.errno not in (errno.EACCES, errno.EAGAIN):
                    raise ISPError(
                        f"{path}: cannot take a lock ({exc.strerror}): the study folder needs a file "
                        "system with POSIX locks (NFSv4, or NFSv3 with its lock daemon)"
                    ) from None
                if time.monotonic() >= deadline:
                    holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
                    raise ConfigError(busy(holder)) from None
                time.sleep(0.2)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)  # releases the lock


def study_lock(out: Path) -> contextlib.AbstractContextManager[None]:
    """The driver's lock: one driver (sequential or Ray) per study folder at a time."""
    return file_lock(
        Path(out) / STUDY_LOCK,
        0.0,
        lambda holder: (
            f"{out}: another isp study is running in this folder ({holder}); one driver per folder (split a grid "
            "between machines with an --out per part, or run it with --ray); if it was just stopped on another "
            "machine, wait a minute"
        ),
    )


def cell_lock(out: Path, cell: Cell) -> contextlib.AbstractContextManager[None]:
    """The lock of the process that works on a cell: an earlier attempt at it that is still being
    torn down (a stopped driver's task, say) finishes dying before the next one starts."""
    return file_lock(
        Path(out) / "cells" / f".{cell.name}.lock",
        CELL_LOCK_WAIT_S,
        lambda holder: (f"cell {cell.name} is still being worked on by {holder} after {CELL_LOCK_WAIT_S:.0f} s"),
    )


@contextlib.contextmanager
def torch_threads(threads: int | None) -> Iterator[None]:
    """torch's intra-op threads set to ``threads`` for the block (unchanged for None). A cell's
    weights depend on its thread count, so runs that must agree bit for bit pin the same count."""
    if threads is None:
        yield
        return
    import torch

    if threads < 1:
        raise ConfigError(f"a cell's torch threads must be at least 1, got {threads}")
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@dataclass(frozen=True)
class CellOutcome:
    """What a cell's job did: its record; the step its training started from (0: from scratch;
    None: it trained nothing, the cell was done or its training finished); its wall seconds."""

    record: dict[str, Any]
    trained_from: int | None
    seconds: float

    @property
    def trained(self) -> bool:
        return self.trained_from is not None


def run_cell(
    spec: StudySpec,
    out: Path,
    cell: Cell,
    threads: int | None = None,
    say: Callable[[str], None] = lambda message: None,
) -> CellOutcome:
    """A cell's job, in whichever process runs it: under the cell's lock, train it (or resume it
    from its last checkpoint, or restart it if it stopped before one) unless it is done, mark it
    done, evaluate the missing frame rotations, and return its record. Running it again for a
    finished cell trains nothing, so a job that is retried after it finished costs seconds.
    The task's demos must exist (:func:`generate_task_data`)."""
    out = Path(out)
    run_dir = cell_dir(out, cell)
    start = time.perf_counter()
    with cell_lock(out, cell), torch_threads(threads):
        remove_debris(run_dir)  # of an earlier attempt that was killed mid-write
        trained_from = None
        if not is_done(out, cell):
            trained_from = _train_cell(spec, cell, dataset_path(out, spec, cell.task), run_dir)
        record = cell_record(spec, out, cell, say)
    return CellOutcome(record, trained_from, time.perf_counter() - start)


def prepare_study(spec: StudySpec, out: Path, only: tuple[str, ...] = ()) -> list[Cell]:
    """Check (or write) ``study.json`` and return the cells to run, in grid order."""
    _check_spec(Path(out), spec)
    return select_cells(cells(spec), only)


def write_results(out: Path, grid: list[Cell], records: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """``results.jsonl`` (atomically) and the report from the records of the finished cells, in
    grid order, whatever order they finished in; returns that list. Only the driver calls this."""
    from isp.train.study_report import write_study_report

    results = [records[cell.name] for cell in grid if cell.name in records]
    atomic_write_text(Path(out) / RESULTS, "".join(json.dumps(r) + "\n" for r in results))
    write_study_report(Path(out), results)  # a stopped study's table holds the cells finished so far
    return results


def _check_spec(out: Path, spec: StudySpec) -> None:
    path = out / SPEC_FILE
    if path.is_file():
        old = StudySpec.from_dict(read_json(path, ConfigError))
        diffs = old.differences(spec)
        if diffs:
            raise ConfigError(f"{out} holds another study ({'; '.join(diffs[:4])}); choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(spec.to_dict(), indent=1))


def remove_debris(run_dir: Path) -> None:
    """Remove the half-written files and directories that a killed process leaves in a run
    directory (``.NAME.*.tmp``, :mod:`isp.atomic`'s, which a finished write renames away). Only the
    holder of the cell's lock may call this: another process's write in progress looks the same."""
    if run_dir.is_dir():
        for path in sorted(run_dir.rglob(".*.tmp"), reverse=True):
            if path.is_dir():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)


def _train_cell(spec: StudySpec, cell: Cell, dataset: Path, run_dir: Path) -> int | None:
    """Train, resume or restart one cell, then mark it done. Returns the step its training started
    from (0: from scratch), or None when there was nothing left to train (an earlier attempt had
    finished the training but not marked the cell done)."""
    from isp.train.config import build_run_config
    from isp.train.trainer import train

    state = _latest_state(run_dir)
    if run_dir.exists() and state is None:
        shutil.rmtree(run_dir)  # stopped before its first checkpoint: nothing to keep
    minutes_left = None
    if spec.minutes is not None:
        minutes_left = spec.minutes - (state["elapsed_s"] / 60 if state else 0.0)
    started = None
    if state is None or not (state.get("finished") or (minutes_left is not None and minutes_left <= 0)):
        config = build_run_config(
            cell.policy,
            dataset,
            n_demos=cell.demos,
            preset=cell.preset,
            overrides=cell_overrides(spec, cell, minutes_left),
        )
        train(config, run_dir, resume=state is not None, echo=lambda message: None)
        started = 0 if state is None else int(state["step"])
    atomic_write_text(run_dir / CELL_DONE, json.dumps({"done": True, "cell": cell.name}))
    return started


def run_study(
    spec: StudySpec,
    out: str | Path,
    echo: Callable[[str], None] = print,
    only: tuple[str, ...] = (),
    threads: int | None = None,
) -> list[dict[str, Any]]:
    """Run (or continue) the study in ``out``, one cell after another in this process; returns the
    records of its cells and writes the results, the table and the plots
    (:mod:`isp.train.study_report`) after every cell.

    ``only``: cell-name patterns (:func:`select_cells`); the other cells are neither run nor
    reported (``results.jsonl`` and the table then hold the selected cells; a run without ``only``
    reports every finished one), so one grid can be split between machines or sessions.
    ``threads``: torch's intra-op threads in every cell (None: as they are)."""
    out = Path(out)
    records: dict[str, dict[str, Any]] = {}
    results: list[dict[str, Any]] = []
    trained_s: list[float] = []
    started = time.perf_counter()
    generated: set[str] = set()
    out.mkdir(parents=True, exist_ok=True)
    with study_lock(out):
        grid = prepare_study(spec, out, only)
        for index, cell in enumerate(grid, 1):
            label = f"[study] cell {index}/{len(grid)} {cell.name}"
            if not is_done(out, cell):
                left = sum(not is_done(out, c) for c in grid[index - 1 :])
                eta = (
                    f"ETA {format_minutes(left * sum(trained_s) / len(trained_s))}"
                    if trained_s
                    else (
                        f"ETA {format_minutes(left * 60 * spec.minutes)} + evaluations"
                        if spec.minutes
                        else "ETA after this cell"
                    )
                )
                eta += f" ({format_minutes(time.perf_counter() - started)} so far)" if trained_s else ""
                echo(
                    f"{label}: {'resuming' if cell_dir(out, cell).exists() else 'training'}; "
                    f"{left - 1} more to run after it; {eta}"
                )
                if cell.task not in generated:  # once per task and session (a file from a stopped session is completed)
                    generate_task_data(spec, out, cell.task)
                    generated.add(cell.task)
            outcome = run_cell(spec, out, cell, threads, say=lambda message, label=label: echo(f"{label}: {message}"))
            if outcome.trained:
                trained_s.append(outcome.seconds)
            records[cell.name] = outcome.record
            results = write_results(out, grid, records)
    echo(f"[study] {len(grid)} cells done: {out / 'results.md'}")
    return results


def format_minutes(seconds: float) -> str:
    return f"{seconds / 60:.0f} min" if seconds >= 60 else f"{seconds:.0f} s"
