"""``isp study --ray``: a study's cells as Ray tasks on a real multi-node Ray cluster, a SIGKILLed cell,
a stopped driver, and the same weights and records as the sequential runner.

The cluster is Ray's own ``ray.cluster_utils.Cluster`` (a head and a worker node, one CPU each, so
two cells run at a time) on this machine. Every Ray process binds to 127.0.0.1: Ray reads
``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER`` when it is imported, so it is set here, before any import of
Ray in this process, and the cluster's processes inherit it; the slow test checks that no socket of
this process or its children leaves loopback. Ray's session files go under a temporary folder of the
test's (``RAY_TMPDIR``), removed at its end with the cluster.
"""

from __future__ import annotations

import os

os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # noqa: E402 - before Ray is imported (see above)

import ipaddress
import json
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest

from isp.cli import main
from isp.errors import ConfigError, ISPError
from isp.train.study import StudySpec, cells, run_study
from isp.train.study_ray import Node, RayStudy, _host_port, cell_shape, check_reachable, probe_storage

# 2 methods x 2 seeds, 10 steps at batch 16: 6 steps (one epoch, checkpointed) then 4; no rollouts
SPEC = StudySpec(
    methods=("diffusion_policy:small", "isp_so2"),
    tasks=("lift",),
    demos=(2,),
    seeds=(0, 1),
    preset="tiny",
    image_size=48,
    steps=10,
    eval_every=0,
    episodes=1,
    workers=1,
    overrides={
        "train.batch_size": "16",
        "train.num_workers": "0",
        "train.checkpoint_every": "1",
        "train.action_error_every": "1",
        "train.action_error_windows": "2",
        "data.rotation_augmentation": "false",
    },
)
#: the run-dependent numbers of a record: wall-clock times
TIMED = ("wall_s",)


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


# ----- without a cluster ------------------------------------------------------------------------------
def test_addresses_parse_and_an_unreachable_one_is_one_line_before_any_cell(tmp_path, capsys):
    assert _host_port("auto") is None
    assert _host_port("10.0.0.5:6380") == ("10.0.0.5", 6380)
    assert _host_port("head-node") == ("head-node", 6379)
    assert _host_port("ray://head:10001") == ("head", 10001)
    with pytest.raises(ConfigError, match="not a port number"):
        _host_port("head:http")
    port = _free_port()
    start = time.perf_counter()
    with pytest.raises(ConfigError, match=f"no Ray cluster answers at 127.0.0.1:{port}"):
        check_reachable(f"127.0.0.1:{port}")
    assert time.perf_counter() - start < 5

    out = tmp_path / "study"
    argv = [
        "study",
        "--out",
        str(out),
        "--methods",
        "isp_so2",
        "--tasks",
        "lift",
        "--demos",
        "2",
        "--steps",
        "1",
        "--ray",
        f"127.0.0.1:{port}",
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert (
        len(err.splitlines()) == 1 and err.startswith("isp study: error: --ray 127.0.0.1:") and "Traceback" not in err
    )
    assert not (out / "cells").exists() and not (out / "data").exists()


def test_cli_refuses_ray_options_without_ray_and_an_override_taken_for_the_address(tmp_path, capsys):
    base = ["study", "--out", str(tmp_path / "s"), "--methods", "isp_so2", "--tasks", "lift", "--demos", "2"]
    for extra, fragment in (
        (["--cell-gpus", "1"], "give --ray [ADDRESS] too"),
        (["--cell-retries", "5"], "give --ray [ADDRESS] too"),
        (["--ray", "train.lr=1e-3"], "put KEY=VALUE overrides before --ray"),
        (["--cell-cpus", "0"], "--cell-cpus must be at least 1"),
    ):
        assert main([*base, *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and fragment in err, err
    assert not (tmp_path / "s").exists()


def test_a_cells_default_resources_fit_its_cluster():
    gpu_box = [Node("a", "10.0.0.1", "a", 32, 8), Node("b", "10.0.0.2", "b", 32, 8), Node("h", "10.0.0.3", "h", 4, 0)]
    cpu_box = [Node("a", "10.0.0.1", "a", 16, 0), Node("h", "10.0.0.3", "h", 2, 0)]
    cuda = StudySpec(methods=("isp_so2",), tasks=("lift",), demos=(2,), steps=1, device="cuda")
    cpu = StudySpec(methods=("isp_so2",), tasks=("lift",), demos=(2,), steps=1, device="cpu")
    assert cell_shape(cuda, gpu_box, None, None) == (4, 1.0)  # one GPU and a GPU's share of its node's CPUs
    assert cell_shape(cuda, gpu_box, None, 0.5) == (2, 0.5)
    assert cell_shape(cpu, cpu_box, None, None) == (16, 0.0)  # the whole of the largest CPU node
    assert cell_shape(cpu, gpu_box, 3, None) == (3, 0.0)
    assert [n.slots(4, 1.0) for n in gpu_box] == [8, 8, 0] and cpu_box[0].slots(16, 0) == 1


def test_storage_probe_says_what_a_node_cannot_do(tmp_path):
    token = "abc"
    assert (
        probe_storage(str(tmp_path), token, "n1") == "does not see the driver's files in it (No such file or directory)"
    )
    (tmp_path / f".isp-probe-{token}").write_text("another study's token")
    assert probe_storage(str(tmp_path), token, "n1") == "sees another folder at that path"
    (tmp_path / f".isp-probe-{token}").write_text(token)
    assert probe_storage(str(tmp_path), token, "n1") is None
    assert sorted(p.name for p in tmp_path.iterdir()) == [f".isp-probe-{token}"]  # its own file is removed
    (tmp_path / f".isp-probe-{token}-n1").mkdir()  # something that cannot be written over
    assert probe_storage(str(tmp_path), token, "n1").startswith("cannot write in it (")


def test_one_driver_per_study_folder(tmp_path):
    """A second driver on a folder whose lock another process holds is refused in one line (POSIX
    locks belong to processes, so the holder is a child process)."""
    out = tmp_path / "study"
    out.mkdir()
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            (
                "import sys, time; from pathlib import Path; from isp.train.study import study_lock\n"
                f"with study_lock(Path({str(out)!r})):\n    print('locked', flush=True); time.sleep(60)"
            ),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(ConfigError, match=f"another isp study is running in this folder \\(pid {holder.pid} on "):
            run_study(SPEC, out, echo=lambda message: None)
    finally:
        holder.kill()
        holder.wait()
    assert not (out / "cells").exists()


# ----- on a local two-node Ray cluster ------------------------------------------------------------------
def _children(pid: int) -> set[int]:
    """``pid`` and its descendants, from /proc."""
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                parents[int(entry.name)] = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
    family, grew = {pid}, True
    while grew:
        new = {child for child, parent in parents.items() if parent in family} - family
        family |= new
        grew = bool(new)
    return family


def _address(hex_address: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address:
    host = bytes.fromhex(hex_address.split(":")[0])
    # /proc/net prints each 32-bit word of the address in host (little-endian) order
    host = b"".join(host[i : i + 4][::-1] for i in range(0, len(host), 4))
    return ipaddress.ip_address(host)


def _sockets(pids: set[int]) -> list[tuple[str, str, str]]:
    """(protocol, local address, remote address) of every internet socket the processes hold."""
    inodes: set[str] = set()
    for pid in pids:
        try:
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                target = os.readlink(fd)
                if target.startswith("socket:["):
                    inodes.add(target[8:-1])
        except OSError:
            continue
    found = []
    for protocol in ("tcp", "tcp6", "udp", "udp6"):
        for line in Path(f"/proc/net/{protocol}").read_text().splitlines()[1:]:
            fields = line.split()
            if fields[9] in inodes:
                found.append((protocol, str(_address(fields[1])), str(_address(fields[2]))))
    return found


def _is_loopback(text: str) -> bool:
    address = ipaddress.ip_address(text)
    mapped = getattr(address, "ipv4_mapped", None)
    return address.is_loopback or (mapped is not None and mapped.is_loopback)


def _off_loopback(found: list[tuple[str, str, str]]) -> list[tuple[str, str, str]]:
    """The sockets bound or connected off loopback (an unconnected socket's remote is all zeros)."""
    return [
        s
        for s in found
        if not _is_loopback(s[1]) or not (_is_loopback(s[2]) or ipaddress.ip_address(s[2]).is_unspecified)
    ]


def _cell_process(name: str) -> int | None:
    """The pid of the Ray worker running the task named ``name`` (Ray titles it ``ray::<name>``)."""
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if (entry / "cmdline").read_bytes().split(b"\0")[0] == f"ray::{name}".encode():
                    return int(entry.name)
            except OSError:
                continue
    return None


class Killer(threading.Thread):
    """Waits for the first cell that has checkpointed mid-training (epoch 1 done, not finished),
    SIGKILLs its Ray worker there, and samples the sockets of this process tree meanwhile."""

    def __init__(self, out: Path):
        super().__init__(daemon=True)
        self.out, self.victim, self.step, self.sockets = out, None, None, []
        self.halt = threading.Event()

    def run(self) -> None:
        deadline = time.monotonic() + 600
        while not self.halt.is_set() and time.monotonic() < deadline:
            for cell in cells(SPEC):
                path = self.out / "cells" / cell.name / "checkpoints" / "latest" / "training_state.json"
                try:
                    state = json.loads(path.read_text())["state"]
                except (OSError, ValueError, KeyError):
                    continue
                if not 0 < state["step"] < SPEC.steps or state["finished"]:
                    continue
                pid = _cell_process(cell.name)
                if pid is not None:
                    self.sockets += _sockets(_children(os.getpid()))
                    os.kill(pid, signal.SIGKILL)
                    self.victim, self.step = cell.name, state["step"]
                    return
            time.sleep(0.05)


def _without_times(record: dict) -> dict:
    record = {k: v for k, v in record.items() if k not in TIMED}
    record["evals"] = [e[1:] for e in record["evals"]]
    record["action_errors"] = [e[1:] for e in record["action_errors"]]
    return record


def _checkpoint_files(out: Path) -> dict[str, bytes]:
    """Every checkpoint file of every cell: the training state's JSON without its wall time, the
    dataset path in the configs (another study folder) as OUT."""
    files = {}
    for path in sorted((out / "cells").rglob("checkpoints/*/*")):
        data = path.read_bytes().replace(str(out).encode(), b"OUT")
        if path.name == "training_state.json":
            state = json.loads(data)
            state["state"].pop("elapsed_s")
            data = json.dumps(state, sort_keys=True).encode()
        files[str(path.relative_to(out))] = data
    return files


@pytest.mark.slow
def test_ray_study_survives_a_killed_cell_and_a_stopped_driver_with_the_sequential_weights(tmp_path, monkeypatch):
    """The same 4-cell grid sequentially (one torch thread per cell) and on a two-node Ray cluster
    (one CPU a node: 2 cells at a time, one thread each). On Ray, one cell's worker is SIGKILLed after
    its first checkpoint (Ray retries it and it resumes there) and the driver is stopped after the next
    cell finishes; the same call again finishes the grid. The weights, optimiser and RNG states of
    every checkpoint and the records (less their wall times) are bit for bit the sequential ones; each
    cell finished once; results.jsonl holds one record per cell.

    On the 2-core machine it took 76 s with another process using about one core, and 3.5-4 minutes
    with it using both: the sequential grid, the cluster's start (about 6-13 s), the Ray grid with
    its retry and restart, and a failing cell; the printed times say how long each part took."""
    import ray
    from ray._private import ray_constants
    from ray.cluster_utils import Cluster

    assert not ray_constants.ENABLE_RAY_CLUSTER, (
        "Ray was imported before this module set RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
    )
    t0 = time.perf_counter()
    run_study(SPEC, tmp_path / "seq", echo=lambda message: None, threads=1)
    sequential_s = time.perf_counter() - t0

    # Ray's sessions, logs and its current-cluster file go under a folder of the test's (a short path:
    # Ray's socket paths live under it), removed at the end
    temp_dir = tempfile.mkdtemp(prefix="isp-ray-", dir="/tmp")
    monkeypatch.setenv("RAY_TMPDIR", temp_dir)
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        cluster_s = time.perf_counter() - t0 - sequential_s

        # a cluster without the resources a cell asks for: one line, before any cell
        with pytest.raises(
            ConfigError, match="no node of the Ray cluster at .* has the 2 CPUs and 0 GPUs a cell asks for"
        ):
            RayStudy(SPEC, tmp_path / "big", address=cluster.address, cell_cpus=2, echo=lambda m: None).run()
        assert not (tmp_path / "big" / "cells").exists()

        # the same demos (the generator is deterministic; copying saves generating them again): the
        # study's demo job finds the file complete, and its cells wait for that job as always
        out = tmp_path / "ray"
        (out / "data").mkdir(parents=True)
        shutil.copy2(tmp_path / "seq" / "data" / "lift_48px.hdf5", out / "data")
        killer = Killer(out)
        killer.start()
        messages: list[str] = []

        class Stop(Exception):
            pass

        def stop_after_the_retry(message: str) -> None:
            messages.append(message)
            print(f"{time.perf_counter() - t0:6.1f} {message}")
            if "finished on" in message and any("attempt 2" in m for m in messages):
                raise Stop

        first = RayStudy(SPEC, out, address=cluster.address, cell_cpus=1, echo=stop_after_the_retry)
        with pytest.raises(Stop):
            first.run()
        killer.halt.set()
        killer.join()
        assert killer.victim is not None, messages
        retried = [m for m in messages if killer.victim in m and "attempt 2" in m]
        assert len(retried) == 1 and f"resuming at step {killer.step} (Ray retried it" in retried[0], messages
        assert "stopped:" in messages[-1]

        second_messages: list[str] = []

        def say(message: str) -> None:
            second_messages.append(message)
            print(f"{time.perf_counter() - t0:6.1f} {message}")

        second = RayStudy(SPEC, out, address=cluster.address, cell_cpus=1, echo=say)
        records = second.run()
        ray_s = time.perf_counter() - t0 - sequential_s - cluster_s
        sockets = killer.sockets + _sockets(_children(os.getpid()))

        # a cell that fails by itself is reported, not retried, and the study ends with one line naming it
        broken = StudySpec(
            **{
                **SPEC.to_dict(),
                "seeds": (0,),
                "methods": ("isp_so2",),
                "overrides": {**SPEC.overrides, "policy.no_such_key": "1"},
            }
        )
        (tmp_path / "broken" / "data").mkdir(parents=True)
        shutil.copy2(tmp_path / "seq" / "data" / "lift_48px.hdf5", tmp_path / "broken" / "data")
        told: list[str] = []
        with pytest.raises(ISPError, match="1 of 1 cells failed \\(lift-2d-isp_so2-tiny-s0: .*no_such_key"):
            RayStudy(broken, tmp_path / "broken", address=cluster.address, cell_cpus=1, echo=told.append).run()
        assert not any("attempt 2" in m for m in told), told
    finally:
        ray.shutdown()
        cluster.shutdown()
        shutil.rmtree(temp_dir, ignore_errors=True)
    print(
        f"\nsequential {sequential_s:.0f} s; cluster start {cluster_s:.0f} s; Ray, killed cell and stopped driver "
        f"included, {ray_s:.0f} s; {len(sockets)} sockets sampled, all on loopback"
    )

    # Ray processes (head, worker node, workers) and the driver: nothing off loopback
    assert len(sockets) > 10 and not _off_loopback(sockets), _off_loopback(sockets)

    # every cell finished exactly once over the two sessions, the killed one from its checkpoint
    finished = [job for study in (first, second) for job in study.jobs.values() if job.result is not None]
    names = [job.cell.name for job in finished]
    done_first = {job.cell.name for job in first.jobs.values() if job.result is not None}
    # a cell whose attempt finished its training as the first driver stopped, too late to report it:
    # the second driver finds it done and does not run it
    finished_unreported = {c.name for c in cells(SPEC)} - set(second.jobs) - done_first
    assert len(done_first) >= 1
    assert sorted(names + sorted(finished_unreported)) == sorted(c.name for c in cells(SPEC)), (
        names,
        finished_unreported,
    )
    assert f"4 cells: {4 - len(second.jobs)} done, {len(second.jobs)} to run" in second_messages[1]
    assert not set(second.jobs) & done_first  # a finished cell is not run again
    # the job that finished the killed cell resumed it from a checkpoint, or found its training done
    # by an attempt that the stopped driver cancelled before it could mark the cell done
    victims = [job.result for job in finished if job.cell.name == killer.victim]
    assert len(victims) == (killer.victim not in finished_unreported), victims
    assert all(v["trained_from"] is None or v["trained_from"] >= killer.step for v in victims), victims
    assert "4 cells done" in second_messages[-1]

    # the records and the checkpoints are the sequential runner's
    sequential = [json.loads(line) for line in (tmp_path / "seq" / "results.jsonl").read_text().splitlines()]
    on_ray = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert [r["cell"] for r in on_ray] == [c.name for c in cells(SPEC)]
    assert (
        [_without_times(r) for r in on_ray]
        == [_without_times(r) for r in sequential]
        == [_without_times(r) for r in records]
    )
    assert all(r["steps"] == SPEC.steps and len(r["action_errors"]) == 2 for r in on_ray)
    ours, theirs = _checkpoint_files(out), _checkpoint_files(tmp_path / "seq")
    assert sorted(ours) == sorted(theirs) and len(ours) >= 4 * 4
    assert [name for name in ours if ours[name] != theirs[name]] == []
