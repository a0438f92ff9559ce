"""Wall time of a tiny study grid run sequentially and on a local Ray cluster, and Ray's cost per cell.

    python benchmarks/study_ray_overhead.py [--out /tmp/isp-ray-bench]

The grid is tests/train/test_study_ray.py's (2 methods x 2 seeds on lift, 2 demos, 10 steps at
batch 16, no rollouts), each cell with one torch thread. On this machine, one after another in one
process:

1. sequential: ``run_study`` (one cell after another in this process);
2. Ray, 2 cells at a time: a two-node ``ray.cluster_utils.Cluster`` (one CPU a node);
3. Ray, 1 cell at a time: a one-node cluster with one CPU, so that its cells run one after another
   as the sequential ones do: (3 - 1) / cells is Ray's cost per cell, the session's start included.

Each study generates its own demos. The clusters bind to 127.0.0.1 (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``)
and their start is timed apart. It also prints each Ray session's start (connecting, the storage
check), each cell's job as timed in its worker (``run_cell``; in a fresh worker that includes
importing torch and the policies) and, one at a time, the time from one cell's record to the next
less the next cell's job: the scheduling, the worker, the transfers and the driver's polling.
"""

from __future__ import annotations

import os

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # before Ray is imported

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import torch

from isp.train.study import StudySpec, cells, run_study
from isp.train.study_ray import RayStudy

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


def on_cluster(out: Path, cpus_per_node: list[int]) -> tuple[float, float, RayStudy]:
    """(cluster start s, study s, the study) on a fresh local cluster of nodes with these CPUs."""
    import ray
    from ray.cluster_utils import Cluster

    temp_dir = tempfile.mkdtemp(prefix="isp-ray-", dir="/tmp")
    os.environ["RAY_TMPDIR"] = temp_dir  # Ray's sessions, logs and current-cluster file: removed at the end
    start = time.perf_counter()
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": cpus_per_node[0], "include_dashboard": False})
    try:
        for cpus in cpus_per_node[1:]:
            cluster.add_node(num_cpus=cpus)
        cluster.wait_for_nodes()
        started = time.perf_counter()
        study = RayStudy(SPEC, out, address=cluster.address, cell_cpus=1, echo=lambda message: None)
        study.began = time.time()
        study.run()
        return started - start, time.perf_counter() - started, study
    finally:
        ray.shutdown()
        cluster.shutdown()
        shutil.rmtree(temp_dir, ignore_errors=True)
        del os.environ["RAY_TMPDIR"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default=None, help="folder for the three studies (default: a temporary one, removed)")
    args = parser.parse_args()
    root = Path(args.out or tempfile.mkdtemp(prefix="isp-ray-bench-"))
    torch.set_num_threads(1)
    n = len(cells(SPEC))
    try:
        start = time.perf_counter()
        run_study(SPEC, root / "sequential", echo=lambda message: None, threads=1)
        sequential = time.perf_counter() - start
        print(f"sequential: {sequential:.1f} s for {n} cells", flush=True)
        boot2, two, study2 = on_cluster(root / "ray2", [1, 1])
        print(
            f"Ray, 2 cells at a time (2 nodes x 1 CPU): {two:.1f} s (the cluster's start, apart: {boot2:.1f} s)",
            flush=True,
        )
        boot1, one, study1 = on_cluster(root / "ray1", [1])
        print(
            f"Ray, 1 cell at a time (1 node x 1 CPU): {one:.1f} s (the cluster's start, apart: {boot1:.1f} s)",
            flush=True,
        )
        print(
            f"Ray's cost per cell, 1 at a time against sequential: {(one - sequential) / n:.1f} s "
            f"(speed-up with 2 at a time: {sequential / two:.2f}x)"
        )
        for label, study in (("2 at a time", study2), ("1 at a time", study1)):
            jobs = sorted(study.jobs.values(), key=lambda job: job.returned)
            inside = [job.result["seconds"] for job in jobs]
            print(
                f"  {label}: the session's start (connect, storage check, the records so far) "
                f"{min(job.submitted for job in jobs) - study.began:.1f} s; each cell's job in its worker "
                f"{', '.join(f'{s:.1f}' for s in inside)} s (the first ones in fresh workers, with their imports)"
            )
        jobs = sorted(study1.jobs.values(), key=lambda job: job.returned)
        gaps = [b.returned - a.returned - b.result["seconds"] for a, b in zip(jobs, jobs[1:])]
        print(
            f"  1 at a time, from one cell's record to the next, less the next cell's job: "
            f"{', '.join(f'{g:.2f}' for g in gaps)} s (scheduling, the worker, transfers, the driver's polling)"
        )
    finally:
        if args.out is None:
            shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
