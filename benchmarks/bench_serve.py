"""Figures for the policy server (prints them; not a test).

1. Round-trip overhead of ``PolicyClient.get_action`` over in-process ``predict_action`` (through the
   same SeededAgent) on loopback, at 84x84 and 224x224 frames; and the camera pipeline's cost on a
   720x720 GoPro frame (crop 480, resize 224).
2. Requests/s and latency with 1, 4 and 16 concurrent clients (one model, one inference worker).
3. ``--parts closed_loop``: the closed loop in simulation over the network against the in-process
   evaluation runner on the same seeds (see ``isp.serve.closed_loop``).

    .venv/bin/python benchmarks/bench_serve.py [--checkpoint DIR] [--inference-steps 2] [--repeats 30]
    .venv/bin/python benchmarks/bench_serve.py --parts closed_loop --episodes 4 --horizon 80
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time

# Passive OpenMP waiting (set before torch loads): the in-process reference and the server's worker
# thread each own an OpenMP team; spinning idle threads of one would slow the other down on 2 cores.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
import torch  # noqa: E402

import isp  # noqa: E402
from isp.data.camera import CameraPipeline  # noqa: E402
from isp.serve.client import PolicyClient  # noqa: E402
from isp.serve.server import PolicyServer, ServerThread  # noqa: E402
from isp.serve.session import SeededAgent  # noqa: E402


def frame(rng: np.random.Generator, size: int) -> dict[str, np.ndarray]:
    quat = rng.normal(size=4)
    return {
        "image": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
        "eef_pos": np.array([0.0, 0.0, 0.9]) + 0.05 * rng.normal(size=3),
        "eef_quat": quat / np.linalg.norm(quat),
        "gripper_qpos": np.array([0.02, -0.02]),
    }


def ms(values: list[float]) -> str:
    return f"median {statistics.median(values):7.2f} ms  (p10 {np.percentile(values, 10):6.2f}, p90 {np.percentile(values, 90):6.2f})"


def overhead(policy, url: str, size: int, repeats: int) -> None:
    """In-process and networked calls interleaved, so both see the same machine load."""
    rng = np.random.default_rng(0)
    frames = [frame(rng, size) for _ in range(repeats)]
    agent = SeededAgent(policy)
    agent.reset(seed=0)
    local, remote, transport = [], [], []
    with PolicyClient(url) as client:
        client.reset(seed=0)
        agent.act(frames[0])
        client.get_action(frames[0])
        for f in frames:
            t = time.perf_counter()
            agent.act(f)
            local.append((time.perf_counter() - t) * 1e3)
            t = time.perf_counter()
            client.get_action(f)
            remote.append((time.perf_counter() - t) * 1e3)
            transport.append(client.latency.last_overhead_ms)
    paired = [r - l for r, l in zip(remote, local)]
    print(f"  {size}x{size}: in-process  {ms(local)}")
    print(f"  {size}x{size}: round trip  {ms(remote)}")
    print(f"  {size}x{size}: overhead, round trip - in-process (paired): {ms(paired)}")
    print(f"  {size}x{size}: transport + codec + checks (round trip - server inference - queue): {ms(transport)}")


def throughput(url: str, clients: int, seconds: float) -> None:
    rng = np.random.default_rng(1)
    frames = [frame(rng, 84) for _ in range(clients)]
    latencies: list[float] = []
    errors: list[Exception] = []
    start_barrier = threading.Barrier(clients + 1)
    stop = threading.Event()

    def robot(i: int) -> None:
        try:
            with PolicyClient(url, timeout=120) as client:
                client.reset(seed=i)
                start_barrier.wait()
                while not stop.is_set():
                    t = time.perf_counter()
                    client.get_action(frames[i])
                    latencies.append((time.perf_counter() - t) * 1e3)
        except Exception as exc:  # reported below
            errors.append(exc)

    threads = [threading.Thread(target=robot, args=(i,)) for i in range(clients)]
    for t in threads:
        t.start()
    start_barrier.wait()
    t0 = time.perf_counter()
    time.sleep(seconds)
    stop.set()
    for t in threads:
        t.join()
    elapsed = time.perf_counter() - t0
    print(
        f"  {clients:2d} clients: {len(latencies) / elapsed:7.1f} requests/s, latency {ms(latencies)}"
        + (f", {len(errors)} errors: {errors[0]}" if errors else "")
    )


def memory(policy, cycles: int) -> None:
    """Server memory over many sessions: each client resets, infers and leaves; every other one
    leaves with its request still queued. RSS of this process (server thread + clients)."""
    from websockets.sync.client import connect

    from isp.serve import protocol

    def rss_mib() -> float:
        with open("/proc/self/status") as status:
            return int(next(line for line in status if line.startswith("VmRSS")).split()[1]) / 1024

    f = frame(np.random.default_rng(3), 224)
    with ServerThread(PolicyServer(policy)) as server:

        def run(n: int) -> None:
            for i in range(n):
                with PolicyClient(server.url) as client:
                    client.reset(seed=i)
                    client.get_action(f)
                with connect(server.url, compression=None, proxy=None) as ws:  # leaves mid-request
                    ws.send(protocol.pack({"type": "infer", "obs": f}))

        run(10)
        base = rss_mib()
        for k in range(3):
            threads = [threading.Thread(target=run, args=(cycles // 4,)) for _ in range(4)]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            time.sleep(0.5)
            print(
                f"  after {2 * (k + 1) * (cycles // 4) * 4} more sessions: RSS {rss_mib():.0f} MiB (baseline {base:.0f}), "
                f"open sessions {len(server.server.sessions)}, queued jobs {server.server._jobs}"
            )


def camera_cost(repeats: int) -> None:
    camera = CameraPipeline(crop=480, resize=224)
    raw = np.random.default_rng(2).integers(0, 256, (720, 720, 3), dtype=np.uint8)
    camera(raw)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        camera(raw)
        times.append((time.perf_counter() - t) * 1e3)
    print(f"  camera pipeline 720x720 -> crop 480 -> area resize 224: {ms(times)}")


@contextlib.contextmanager
def served(checkpoint, threads: int | None):
    """``isp serve`` in a subprocess (as deployed; its GIL is not shared with the clients) -> url."""
    command = [sys.executable, "-m", "isp.cli", "serve", "--checkpoint", str(checkpoint), "--port", "0"]
    if threads:
        command += ["--threads", str(threads)]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        line = proc.stdout.readline()
        if " on ws://" not in line:
            raise RuntimeError(f"isp serve did not start: {line!r}")
        yield line.split(" on ")[1].split()[0]
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--checkpoint", default=None, help="serve this checkpoint (default: a fresh tiny diffusion_policy)"
    )
    parser.add_argument("--inference-steps", type=int, default=2, help="DDIM steps of the fresh tiny policy")
    parser.add_argument(
        "--parts",
        default="overhead,camera,throughput",
        help="comma-separated: overhead, camera, throughput, memory, closed_loop",
    )
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--seconds", type=float, default=5.0, help="duration of each throughput run")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    parser.add_argument("--episodes", type=int, default=4, help="closed-loop episodes (seeds 0..N-1)")
    parser.add_argument("--task", default="lift")
    parser.add_argument(
        "--horizon", type=int, default=None, help="closed-loop episode length limit (default: the task's)"
    )
    parser.add_argument("--image-size", type=int, default=84, help="closed-loop simulator image size")
    args = parser.parse_args()
    parts = set(args.parts.split(","))
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    with tempfile.TemporaryDirectory() as tmp:
        if args.checkpoint:
            checkpoint = args.checkpoint
        else:
            policy = isp.make_policy("diffusion_policy", preset="tiny", num_inference_steps=args.inference_steps).eval()
            checkpoint = str(policy.save_pretrained(f"{tmp}/ckpt"))
        policy = isp.load_policy(checkpoint)
        print(
            f"policy {policy.name} from {checkpoint}, image_shape {policy.config.image_shape}, torch threads {torch.get_num_threads()}, "
            f"OMP_WAIT_POLICY={os.environ['OMP_WAIT_POLICY']}, load average {os.getloadavg()[0]:.1f}"
        )
        if "overhead" in parts:
            # server on a thread of this process, so that it and the in-process reference share one
            # OpenMP pool (two processes on two cores make each other's spinning threads the bottleneck)
            with ServerThread(PolicyServer(policy)) as server:
                print("round-trip overhead on loopback (server thread in this process, calls interleaved):")
                for size in (84, 224):
                    overhead(policy, server.url, size, args.repeats)
        if "memory" in parts:
            print("memory over many sessions (4 clients at a time, 224x224 frames):")
            memory(policy, args.repeats * 4)
        if "camera" in parts:
            camera_cost(args.repeats)
        if "throughput" in parts:
            # `isp serve` in its own process, as deployed, so the clients' GIL is not the server's
            with served(checkpoint, args.threads) as url:
                print(f"throughput (84x84 frames; `isp serve` process at {url}: one model, one inference worker):")
                for clients in (1, 4, 16):
                    throughput(url, clients, args.seconds)
        if "closed_loop" in parts:
            from isp.serve.closed_loop import compare_closed_loop

            env_kwargs = {"image_size": args.image_size, **({"horizon": args.horizon} if args.horizon else {})}
            result = compare_closed_loop(checkpoint, args.task, seeds=list(range(args.episodes)), env_kwargs=env_kwargs)
            print(result.summary())


if __name__ == "__main__":
    main()
