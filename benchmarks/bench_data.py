"""Data pipeline throughput: samples/s of the training DataLoader (batch 64, 2 workers by default).

Writes a synthetic robomimic file (84x84 eye-in-hand images), decodes it once (in memory, or a
memory-mapped cache with --cache), then times full batches after a warm-up.

    .venv/bin/python benchmarks/bench_data.py [--demos 40 --length 200 --batch 64 --workers 2 --batches 150]
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from isp.data import DataConfig, build_datasets, make_dataloader, write_robomimic_file


def measure(loader, n_batches: int, warmup: int) -> tuple[float, float]:
    """(samples per wall second over ``n_batches`` batches after ``warmup``, CPU microseconds per
    sample summed over the main process and its workers for all batches).

    The CPU figure does not depend on how busy the machine is: on C idle cores the loader can give
    about C * 1e6 / cpu_us samples/s.
    """
    cpu0 = time.process_time() + _children_cpu()
    count, done, start, total = 0, 0, None, 0
    while done < warmup + n_batches:
        iterator = iter(loader)
        for batch in iterator:
            if done == warmup:
                start = time.perf_counter()
            if done >= warmup:
                count += batch["action"].shape[0]
            total += batch["action"].shape[0]
            done += 1
            if done == warmup + n_batches:
                break
        rate = count / (time.perf_counter() - start) if start is not None else 0.0
        del iterator  # joins the workers, so that their CPU time is counted
    return rate, (time.process_time() + _children_cpu() - cpu0) / total * 1e6


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def fetch_cpu_us(dataset, batch: int, n_batches: int) -> float:
    """CPU microseconds per sample of ``__getitems__`` (gather + augmentation) in this process."""
    order = np.random.default_rng(0).permutation(len(dataset))
    start = time.process_time()
    for b in range(n_batches):
        dataset.__getitems__(list(order[(b * batch) % (len(order) - batch) :][:batch]))
    return (time.process_time() - start) / (n_batches * batch) * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", type=int, default=40)
    parser.add_argument("--length", type=int, default=200)
    parser.add_argument("--image", type=int, default=84)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--batches", type=int, default=150)
    parser.add_argument("--warmup", type=int, default=10)
    parser.add_argument("--cache", action="store_true", help="decode into a memory-mapped .npy cache instead of memory")
    parser.add_argument("--file", default=None, help="use this robomimic file instead of a synthetic one")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(args.file) if args.file else Path(tmp) / "bench.hdf5"
        if not args.file:
            t = time.perf_counter()
            write_robomimic_file(path, n_demos=args.demos, length=args.length, image_size=args.image)
            print(
                f"wrote {args.demos} demos x {args.length} steps ({path.stat().st_size / 2**20:.0f} MiB) in {time.perf_counter() - t:.1f} s"
            )
        settings = [
            ("no augmentation", dict()),
            ("z-rotation (training default)", dict(rotation_augmentation=True)),
            ("z-rotation + colour jitter", dict(rotation_augmentation=True, color_jitter=True)),
        ]
        cache_dir = Path(tmp) / "cache" if args.cache else None
        for name, extra in settings:
            t = time.perf_counter()
            train, _, _ = build_datasets(DataConfig(path=path, cache_dir=cache_dir, **extra))
            decode = time.perf_counter() - t
            loader = make_dataloader(train, batch_size=args.batch, num_workers=args.workers, seed=0, drop_last=True)
            rate, total_cpu = measure(loader, args.batches, args.warmup)
            fetch_cpu = fetch_cpu_us(train, args.batch, 30)
            print(
                f"{name:30s} {rate:7.0f} samples/s  (batch {args.batch}, {args.workers} workers, "
                f"{'memmap cache' if args.cache else 'in memory'}, {len(train)} samples, decode/open {decode:.1f} s); "
                f"CPU-us/sample: loader {total_cpu:.0f}, fetch alone {fetch_cpu:.0f}"
            )


if __name__ == "__main__":
    main()
