"""``isp study --ray``: a study's cells as Ray tasks across the machines of a cluster.

The driver (the ``isp study`` process) connects to a Ray cluster (``ADDRESS`` as ``ray.init`` takes
it, ``auto`` for the cluster of the node it runs on; none: a Ray instance on this machine alone),
checks that every node that can take a cell sees and can write the study folder, then submits

- one task per task of the grid that generates its demos (:func:`isp.train.study.generate_task_data`),
  with ``workers`` CPUs for the simulator workers, and
- one task per cell that has work left (:func:`isp.train.study.run_cell`, the sequential runner's
  job), with ``cell_cpus`` CPUs (torch's intra-op threads in the cell) and ``cell_gpus`` GPUs; it
  waits for its task's demos (Ray passes the demo task's result to it).

A cell that asks for a GPU runs in a fresh worker process (``max_calls=1``: its GPU memory goes
with the process); CPU cells reuse their workers (the imports of torch and the policies, seconds
each), as the sequential runner reuses its process. Ray retries a cell whose worker process or node
dies (``retries`` times), and the retry resumes the cell from its last checkpoint in the study
folder, which is why that folder must be on storage every node mounts at the same path (NFS, a
parallel file system). An error of the cell's own (a bad config, a diverged loss) is not retried:
it is reported, the other cells go on, and the driver ends with an error naming the failed cells. As results come back, the driver alone writes ``results.jsonl`` (atomically, in grid
order) and the report, so they hold exactly one record per finished cell. Stopping the driver
cancels its tasks; the same command run again continues where the cluster left off: finished
cells are not trained again and stopped ones resume from their checkpoints.

``ray`` is imported only here, and only when a Ray study starts: the package works without it.
"""

from __future__ import annotations

import logging
import math
import os
import socket
import statistics
import sys
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from isp.atomic import atomic_write_text
from isp.errors import ConfigError, ISPError
from isp.train.study import (
    SPEC_FILE,
    Cell,
    StudySpec,
    _latest_state,
    cell_dir,
    cell_record,
    format_minutes,
    generate_task_data,
    has_work,
    is_done,
    prepare_study,
    run_cell,
    study_lock,
    write_results,
)

#: the Ray release this module is tested with (``pip install 'isp[ray]'``)
RAY_REQUIREMENT = "ray==2.58.2"
#: Ray's default port of a head node's GCS, for an address given without one
DEFAULT_PORT = 6379
#: with "0", a Ray instance that this process starts binds to 127.0.0.1 alone (Ray otherwise binds to
#: the machine's network address, even for a single-machine instance)
LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
#: how long the storage check waits for every node
PROBE_TIMEOUT_S = 120.0
#: seconds between two progress lines while nothing starts or finishes
HEARTBEAT_S = 600.0


# ----- what runs on the workers --------------------------------------------------------------------
def _node() -> tuple[str, str]:
    """(IP, host name) of the node this runs on."""
    import ray

    return ray.util.get_node_ip_address(), socket.gethostname()


def probe_storage(out: str, token: str, node_id: str) -> str | None:
    """On a node: None if ``out`` holds the driver's ``.isp-probe-<token>`` file (so it is the
    driver's folder) and a file can be written and removed there, else what is wrong, in a few words."""
    folder = Path(out)
    try:
        seen = (folder / f".isp-probe-{token}").read_text()
    except OSError as exc:
        return f"does not see the driver's files in it ({exc.strerror or exc})"
    if seen != token:
        return "sees another folder at that path"
    mine = folder / f".isp-probe-{token}-{node_id}"
    try:
        atomic_write_text(mine, token)
        mine.unlink()
    except OSError as exc:
        return f"cannot write in it ({exc.strerror or exc})"
    return None


def _probe_job(out: str, token: str) -> dict[str, Any]:
    import ray

    import isp

    ip, host = _node()
    node_id = ray.get_runtime_context().get_node_id()
    return {"ip": ip, "host": host, "isp": isp.__version__, "error": probe_storage(out, token, node_id)}


def _data_job(spec: StudySpec, out: str, task: str) -> str:
    generate_task_data(spec, Path(out), task)
    return task


def _cell_job(spec: StudySpec, out: str, cell: Cell, threads: int, board: Any, _demos: str | None) -> dict[str, Any]:
    """A cell's Ray task: post its start on the board, run the cell's job, return its record and
    what it did (``_demos``: the result of the task's demo job, which Ray waits for)."""
    entered = time.time()
    ip, host = _node()
    folder = Path(out)
    if not (folder / SPEC_FILE).is_file():
        raise ISPError(
            f"node {ip} ({host}) does not see the study folder {out}: put it on storage every node "
            "mounts at the same path"
        )
    state = None if is_done(folder, cell) else _latest_state(cell_dir(folder, cell))
    board.post.remote(
        {
            "cell": cell.name,
            "ip": ip,
            "host": host,
            "pid": os.getpid(),
            "step": None if state is None else int(state["step"]),
        }
    )
    outcome = run_cell(spec, folder, cell, threads)
    return {
        "record": outcome.record,
        "trained": outcome.trained,
        "trained_from": outcome.trained_from,
        "seconds": outcome.seconds,
        "ip": ip,
        "host": host,
        "pid": os.getpid(),
        "entered": entered,
        "left": time.time(),
    }


class _Board:
    """A small actor the cells post their starts to: the driver's view of what is running (a lost
    board loses progress lines, never a result)."""

    def __init__(self) -> None:
        self._events: list[dict[str, Any]] = []

    def post(self, event: dict[str, Any]) -> None:
        self._events.append(event)

    def since(self, index: int) -> tuple[int, list[dict[str, Any]]]:
        """How many events it holds, and those from ``index`` on (a restarted board holds fewer)."""
        return len(self._events), self._events[index:]


# ----- connecting, and what the cluster holds ---------------------------------------------------------
def import_ray(local: bool) -> Any:
    """The ``ray`` module; for a local instance, bound to loopback (see :data:`LOOPBACK_ENV`) unless
    the caller chose otherwise or imported Ray already."""
    if local and "ray" not in sys.modules:
        os.environ.setdefault(LOOPBACK_ENV, "0")
    try:
        import ray
    except ImportError:
        raise ConfigError(
            f"--ray needs Ray: pip install '{RAY_REQUIREMENT}' (or 'isp[ray]'; scripts/setup.sh installs it)"
        ) from None
    return ray


def _host_port(address: str) -> tuple[str, int] | None:
    """Host and port of a ``HOST[:PORT]`` or ``ray://HOST[:PORT]`` address (None for ``auto``)."""
    if address in ("auto", "local"):
        return None
    rest = address.split("://", 1)[1] if "://" in address else address
    rest = rest.split("/", 1)[0]
    host, _, port = rest.rpartition(":") if ":" in rest else (rest, "", "")
    if not host:
        raise ConfigError(f"--ray {address}: expected HOST:PORT, ray://HOST:PORT or auto")
    try:
        return host.strip("[]"), int(port) if port else (10001 if address.startswith("ray://") else DEFAULT_PORT)
    except ValueError:
        raise ConfigError(f"--ray {address}: {port!r} is not a port number") from None


def check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """A one-line ConfigError unless something accepts TCP connections at the address (Ray itself
    would retry an unreachable address for minutes)."""
    target = _host_port(address)
    if target is None:
        return
    try:
        with socket.create_connection(target, timeout=timeout_s):
            pass
    except OSError as exc:
        raise ConfigError(
            f"--ray {address}: no Ray cluster answers at {target[0]}:{target[1]} "
            f"({exc.strerror or exc}); start one (ray start --head) or give its address"
        ) from None


def connect(ray: Any, address: str | None) -> bool:
    """Connect to the cluster at ``address`` (None: start a Ray instance on this machine); False
    when this process was connected already (then it is left connected)."""
    if ray.is_initialized():
        return False
    options = {"log_to_driver": False, "logging_level": logging.WARNING}
    if address:
        check_reachable(address)
        try:
            ray.init(address=address, **options)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise ConfigError(
                f"--ray {address}: cannot connect to a Ray cluster ({str(exc).splitlines()[0]})"
            ) from None
    else:
        ray.init(include_dashboard=False, **options)
    return True


@dataclass(frozen=True)
class Node:
    node_id: str
    ip: str
    host: str
    cpus: float
    gpus: float

    def fits(self, cpus: float, gpus: float) -> bool:
        return self.cpus >= cpus and self.gpus >= gpus

    def slots(self, cpus: float, gpus: float) -> int:
        """How many tasks of that shape fit on this node at once."""
        by_cpu = math.floor(self.cpus / cpus + 1e-9) if cpus > 0 else math.inf
        by_gpu = math.floor(self.gpus / gpus + 1e-9) if gpus > 0 else math.inf
        count = min(by_cpu, by_gpu)
        return 0 if count == math.inf else int(count)


def alive_nodes(ray: Any) -> list[Node]:
    return [
        Node(
            n["NodeID"],
            n.get("NodeManagerAddress", "?"),
            n.get("NodeManagerHostname", "?"),
            float(n.get("Resources", {}).get("CPU", 0)),
            float(n.get("Resources", {}).get("GPU", 0)),
        )
        for n in ray.nodes()
        if n.get("Alive")
    ]


def describe(nodes: list[Node]) -> str:
    shapes: dict[tuple[float, float], int] = {}
    for node in nodes:
        shapes[node.cpus, node.gpus] = shapes.get((node.cpus, node.gpus), 0) + 1
    return ", ".join(f"{count} x ({cpus:g} CPUs, {gpus:g} GPUs)" for (cpus, gpus), count in shapes.items())


def cell_shape(spec: StudySpec, nodes: list[Node], cell_cpus: int | None, cell_gpus: float | None) -> tuple[int, float]:
    """The CPUs and GPUs a cell asks for: the ones given, else one GPU per cell when the cells train
    on CUDA (``--device cuda``, or ``auto`` on a cluster with GPUs) with the CPUs of a GPU node
    shared between its GPUs, and on a CPU cluster the whole of its largest node."""
    gpu_nodes = [n for n in nodes if n.gpus > 0]
    if cell_gpus is None:
        cell_gpus = 1.0 if spec.device.startswith("cuda") or (spec.device == "auto" and gpu_nodes) else 0.0
    if cell_cpus is None:
        if cell_gpus > 0 and gpu_nodes:
            cell_cpus = max(int(n.cpus // max(n.slots(0, cell_gpus), 1)) for n in gpu_nodes)
        else:
            cell_cpus = int(max((n.cpus for n in nodes), default=1))
        cell_cpus = max(cell_cpus, 1)
    return cell_cpus, cell_gpus


# ----- the driver -------------------------------------------------------------------------------------
@dataclass
class Job:
    """A submitted cell task, as the driver sees it."""

    cell: Cell
    submitted: float
    starts: list[dict[str, Any]] = field(default_factory=list)  # the board's start events, one per attempt
    result: dict[str, Any] | None = None
    returned: float | None = None
    error: str | None = None


class RayStudy:
    """One session of a study on Ray: :meth:`run` checks the cluster, submits the work and collects
    the records (see the module's docstring). ``jobs`` keeps every cell task of the session."""

    def __init__(
        self,
        spec: StudySpec,
        out: str | Path,
        address: str | None = None,
        cell_cpus: int | None = None,
        cell_gpus: float | None = None,
        only: tuple[str, ...] = (),
        echo: Callable[[str], None] = print,
        retries: int = 3,
        poll_s: float = 0.5,
    ):
        if spec.device.startswith("cuda:"):
            raise ConfigError(
                f"--device {spec.device}: on Ray give --device cuda; each cell sees only the GPU Ray gives it"
            )
        if cell_cpus is not None and cell_cpus < 1:
            raise ConfigError(f"--cell-cpus must be at least 1, got {cell_cpus}")
        if cell_gpus is not None and cell_gpus < 0:
            raise ConfigError(f"--cell-gpus must be at least 0, got {cell_gpus}")
        if retries < 0:
            raise ConfigError(f"--cell-retries must be at least 0, got {retries}")
        self.spec, self.out, self.address, self.only, self.echo = spec, Path(out).resolve(), address, only, echo
        self.cell_cpus, self.cell_gpus, self.retries, self.poll_s = cell_cpus, cell_gpus, retries, poll_s
        self.jobs: dict[str, Job] = {}
        self.records: dict[str, dict[str, Any]] = {}
        self.slots = 1

    def run(self) -> list[dict[str, Any]]:
        ray = import_ray(local=not self.address)
        self.out.mkdir(parents=True, exist_ok=True)
        with study_lock(self.out):
            self.grid = prepare_study(self.spec, self.out, self.only)
            ours = connect(ray, self.address)
            try:
                return self._run(ray)
            finally:
                if ours:
                    ray.shutdown()

    # -- before any cell: resources and storage ----------------------------------------------------
    def _check_cluster(self, ray: Any) -> list[Node]:
        nodes = alive_nodes(ray)
        where = f"the Ray cluster at {self.address}" if self.address else "the local Ray instance"
        self.cell_cpus, self.cell_gpus = cell_shape(self.spec, nodes, self.cell_cpus, self.cell_gpus)
        if self.cell_gpus > 0 and self.spec.device == "cpu":
            raise ConfigError(
                f"--cell-gpus {self.cell_gpus:g} with --device cpu: the cells would hold GPUs they "
                "leave idle; give --device cuda, or --cell-gpus 0"
            )
        fitting = [n for n in nodes if n.fits(self.cell_cpus, self.cell_gpus)]
        if not fitting:
            raise ConfigError(
                f"no node of {where} has the {self.cell_cpus} CPUs and {self.cell_gpus:g} GPUs a cell "
                f"asks for (its nodes: {describe(nodes) or 'none'}); lower --cell-cpus / --cell-gpus "
                "or add such nodes"
            )
        self.slots = sum(n.slots(self.cell_cpus, self.cell_gpus) for n in nodes)
        self.data_cpus = float(min(self.spec.workers, max(n.cpus for n in nodes)))
        self.echo(
            f"[study] {where}: {len(nodes)} node(s), {describe(nodes)}; a cell asks for {self.cell_cpus} "
            f"CPU(s) (its torch threads) and {self.cell_gpus:g} GPU(s): {self.slots} cell(s) at a time"
        )
        return [n for n in nodes if n.fits(self.cell_cpus, self.cell_gpus) or n.fits(self.data_cpus, 0)]

    def _check_storage(self, ray: Any, nodes: list[Node]) -> None:
        """Every node that can take work sees the study folder (the driver's token in it) and can
        write in it; one ConfigError line for the first that does not."""
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        import isp

        token = uuid.uuid4().hex
        marker = self.out / f".isp-probe-{token}"
        atomic_write_text(marker, token)
        probe = ray.remote(_probe_job)
        try:
            refs = {
                probe.options(
                    num_cpus=0,
                    max_retries=0,
                    name="isp-storage-check",
                    scheduling_strategy=NodeAffinitySchedulingStrategy(node.node_id, soft=False),
                ).remote(str(self.out), token): node
                for node in nodes
            }
            ready, late = ray.wait(list(refs), num_returns=len(refs), timeout=PROBE_TIMEOUT_S)
            if late:
                node = refs[late[0]]
                raise ConfigError(
                    f"node {node.ip} ({node.host}) did not answer the storage check in {PROBE_TIMEOUT_S:.0f} s"
                )
            for ref in ready:
                node = refs[ref]
                try:
                    answer = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - any failure there is the node's, said in one line
                    raise ConfigError(
                        f"node {node.ip} ({node.host}) cannot run isp's tasks ({_reason(exc)}); every "
                        "node needs the same Python environment with isp installed"
                    ) from None
                if answer["error"] is not None:
                    raise ConfigError(
                        f"node {answer['ip']} ({answer['host']}) cannot use the study folder {self.out}: it "
                        f"{answer['error']}; put --out on storage every node mounts at the same path (NFS, "
                        "a parallel file system)"
                    )
                if answer["isp"] != isp.__version__:
                    raise ConfigError(
                        f"node {answer['ip']} ({answer['host']}) runs isp {answer['isp']}, the driver "
                        f"{isp.__version__}: every node needs the same isp"
                    )
        finally:
            marker.unlink(missing_ok=True)

    # -- the session -------------------------------------------------------------------------------
    def _run(self, ray: Any) -> list[dict[str, Any]]:
        spec, out, grid = self.spec, self.out, self.grid
        nodes = self._check_cluster(ray)
        self._check_storage(ray, nodes)
        todo = [cell for cell in grid if has_work(spec, out, cell)]
        for cell in grid:
            if cell not in todo:
                self.records[cell.name] = cell_record(spec, out, cell)
        if self.records:
            write_results(out, grid, self.records)
        resuming = sum(cell_dir(out, c).exists() and not is_done(out, c) for c in todo)
        self.echo(
            f"[study] {len(grid)} cells: {len(self.records)} done, {len(todo)} to run"
            + (f" ({resuming} resume from their checkpoints)" if resuming else "")
        )
        self.started = time.perf_counter()
        self.failed: dict[str, str] = {}
        if todo:
            self._submit(ray, todo)
            try:
                self._collect(ray)
            except BaseException:
                self._cancel(ray)
                raise
        results = write_results(out, grid, self.records)
        if self.failed:
            shown = "; ".join(f"{name}: {why}" for name, why in list(self.failed.items())[:3])
            raise ISPError(
                f"{len(self.failed)} of {len(grid)} cells failed ({shown}"
                + ("; ..." if len(self.failed) > 3 else "")
                + f"); the {len(results)} finished ones are in "
                f"{out / 'results.jsonl'}; run the same command again to retry the others"
            )
        self.echo(f"[study] {len(grid)} cells done: {out / 'results.md'}")
        return results

    def _submit(self, ray: Any, todo: list[Cell]) -> None:
        spec, out = self.spec, str(self.out)
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        board = ray.remote(num_cpus=0, max_restarts=-1)(_Board)
        try:  # on the driver's node when it is one of the cluster's (not so for a Ray Client driver)
            board = board.options(
                scheduling_strategy=NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=True)
            )
        except Exception:  # noqa: BLE001 - anywhere will do
            pass
        self.board = board.remote()
        self.seen_events, self.board_query = 0, None
        data_job = ray.remote(_data_job)
        # a GPU cell gets a fresh worker process (its GPU memory goes with it, as Ray does for GPU tasks); CPU
        # cells reuse their workers' imports, as the sequential runner does
        cell_job = ray.remote(max_calls=1 if self.cell_gpus > 0 else 0)(_cell_job)
        self.demos: dict[Any, str] = {}
        demos_of: dict[str, Any] = {}
        for task in dict.fromkeys(c.task for c in todo if not is_done(self.out, c)):
            ref = data_job.options(num_cpus=self.data_cpus, max_retries=self.retries, name=f"demos-{task}").remote(
                spec, out, task
            )
            demos_of[task] = ref
            self.demos[ref] = task
        self.pending: dict[Any, Job] = {}
        for cell in todo:
            ref = cell_job.options(
                num_cpus=self.cell_cpus,
                num_gpus=self.cell_gpus,
                max_retries=self.retries,
                retry_exceptions=False,
                name=cell.name,
            ).remote(
                spec,
                out,
                cell,
                self.cell_cpus,
                self.board,
                demos_of.get(cell.task) if not is_done(self.out, cell) else None,
            )
            self.pending[ref] = self.jobs[cell.name] = Job(cell, time.time())
        self.data_failed: dict[str, str] = {}
        self.last_line = time.perf_counter()

    def _collect(self, ray: Any) -> None:
        while self.pending:
            ready, _ = ray.wait(list(self.pending), num_returns=1, timeout=self.poll_s)
            if ready:
                rest = [ref for ref in self.pending if ref not in ready]
                ready += ray.wait(rest, num_returns=len(rest), timeout=0)[0] if rest else []
            changed = self._read_board(ray)
            self._check_demos(ray)
            for ref in ready:
                job = self.pending.pop(ref)
                job.returned = time.time()
                changed = True
                try:
                    job.result = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - reported, the other cells go on
                    job.error = self.data_failed.get(job.cell.task) or _reason(exc)
                    self.failed[job.cell.name] = job.error
                    self.echo(f"[study] cell {job.cell.name} failed: {job.error}")
                    continue
                self.records[job.cell.name] = job.result["record"]
                write_results(self.out, self.grid, self.records)
                best = job.result["record"]["best_success"]
                self.echo(
                    f"[study] cell {job.cell.name} finished on {job.result['host']} in "
                    f"{format_minutes(job.result['seconds'])}"
                    + ("" if best is None else f": best success {100 * best:.0f}%")
                )
            if changed or time.perf_counter() - self.last_line > HEARTBEAT_S:
                self._progress()

    def _check_demos(self, ray: Any) -> None:
        if not self.demos:
            return
        ready, _ = ray.wait(list(self.demos), num_returns=len(self.demos), timeout=0)
        for ref in ready:
            task = self.demos.pop(ref)
            try:
                ray.get(ref)
            except Exception as exc:  # noqa: BLE001 - its cells fail with it
                self.data_failed[task] = f"the demos of {task} could not be generated ({_reason(exc)})"
                self.echo(f"[study] {self.data_failed[task]}")

    def _read_board(self, ray: Any) -> bool:
        """Take in the starts the board has got since the last read (without waiting for it: the
        board's answer to the previous question is collected when it is there)."""
        if self.board_query is None:
            self.board_query = self.board.since.remote(self.seen_events)
            return False
        if not ray.wait([self.board_query], timeout=0)[0]:
            return False
        try:
            count, events = ray.get(self.board_query)
        except Exception:  # noqa: BLE001 - progress only: a lost board loses progress lines
            count, events = self.seen_events, []
        if count < self.seen_events:  # the board was restarted (its node died): read it from the start
            self.seen_events, self.board_query = 0, None
            return False
        self.seen_events = count
        self.board_query = self.board.since.remote(self.seen_events)
        for event in events:
            job = self.jobs[event["cell"]]
            if job.result is not None or job.error is not None:
                continue
            job.starts.append(event)
            where = f"on {event['host']} ({event['ip']})"
            step = event["step"]
            if len(job.starts) == 1:
                self.echo(
                    f"[study] cell {job.cell.name}: {'training' if step is None else f'resuming at step {step}'} {where}"
                )
            else:
                self.echo(
                    f"[study] cell {job.cell.name}: attempt {len(job.starts)} {where}, "
                    + ("starting again (no checkpoint yet)" if step is None else f"resuming at step {step}")
                    + " (Ray retried it: its worker or node died)"
                )
        return bool(events)

    def _progress(self) -> None:
        self.last_line = time.perf_counter()
        done, failed = len(self.records), len(self.failed)
        # a killed attempt counts as started until its retry posts: at most what the cluster holds at once
        running = min(sum(1 for job in self.pending.values() if job.starts), self.slots)
        left = len(self.grid) - done - failed - running
        trained = [job.result["seconds"] for job in self.jobs.values() if job.result and job.result["trained"]]
        remaining = running + left
        waves = math.ceil(remaining / max(self.slots, 1))
        if not remaining:
            eta = "ETA 0 s"
        elif trained:
            eta = f"ETA {format_minutes(statistics.fmean(trained) * remaining / max(min(self.slots, remaining), 1))}"
        elif self.spec.minutes:
            eta = f"ETA {format_minutes(waves * 60 * self.spec.minutes)} + evaluations"
        else:
            eta = "ETA after the first cell"
        self.echo(
            f"[study] {done}/{len(self.grid)} done, {running} running, {left} left"
            + (f", {failed} failed" if failed else "")
            + f"; {eta} ({format_minutes(time.perf_counter() - self.started)} so far)"
        )

    def _cancel(self, ray: Any) -> None:
        """Stop this session's tasks (a stopped driver): their cells resume next time."""
        refs = list(getattr(self, "pending", {})) + list(getattr(self, "demos", {}))
        for ref in refs:
            try:
                ray.cancel(ref, force=True)
            except Exception:  # noqa: BLE001 - finished meanwhile, or already gone
                pass
        self.echo(f"[study] stopped: {len(refs)} task(s) cancelled; run the same command to continue")


def _reason(exc: BaseException) -> str:
    """One line for a task's failure: the cell's own error message (an :class:`ISPError`'s is its
    text), else its type and first line (a worker or node lost ``retries`` + 1 times, ...)."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, ISPError):
        return str(cause)
    if cause is not None:
        exc = cause
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


def run_study_ray(
    spec: StudySpec,
    out: str | Path,
    address: str | None = None,
    cell_cpus: int | None = None,
    cell_gpus: float | None = None,
    only: tuple[str, ...] = (),
    echo: Callable[[str], None] = print,
    retries: int = 3,
) -> list[dict[str, Any]]:
    """Run (or continue) the study in ``out`` on Ray; returns the records of its cells, as
    :func:`isp.train.study.run_study` does (the same records, given the same ``cell_cpus`` threads
    there and the same kind of machine)."""
    return RayStudy(spec, out, address, cell_cpus, cell_gpus, only, echo, retries).run()
