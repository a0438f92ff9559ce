"""Time the image-to-sphere encoder (C8 CNN + projection + harmonics + correction); prints figures.

    python benchmarks/bench_encoder.py [--device cpu|cuda] [--threads N] [--repeats R] [--batches 1 64]

For the paper size (image 3x76x76, fields 16/16/32/64/128, 1024 channels, nside 8, lmax 6) and the
policy's ``tiny`` preset (3x44x44, fields 2/2/2/2/2, 8 channels, nside 4, lmax 3), at each batch
size: eval forward under ``torch.no_grad()`` (filters cached), training forward (filters expanded),
and training forward + backward; the median of ``repeats`` timed runs after one warm-up run. On
the CPU it also prints the process CPU time per run divided by the thread count: on a shared,
busy machine that is closer to what the run takes on idle cores than the wall time is.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch

from isp.geometry.rotations import random_rotations
from isp.nn.sphere import ImageToSphereEncoder

CONFIGS = {
    "paper": dict(image_shape=(3, 76, 76), channels=(16, 16, 32, 64, 128), out_channels=1024, nside=8, lmax=6),
    "tiny": dict(image_shape=(3, 44, 44), channels=(2, 2, 2, 2, 2), out_channels=8, nside=4, lmax=3),
}


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def timed(fn, device: torch.device, repeats: int) -> tuple[float, float]:
    """Median wall seconds and median process CPU seconds per thread of ``repeats`` calls (after a warm-up)."""
    fn()
    _sync(device)
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        _sync(device)
        wall.append(time.perf_counter() - start)
        cpu.append((time.process_time() - start_cpu) / torch.get_num_threads())
    return statistics.median(wall), statistics.median(cpu)


def _ms(times: tuple[float, float], device: torch.device) -> str:
    wall, cpu = times
    return f"{wall * 1e3:9.1f} ms" + (f" (cpu {cpu * 1e3:8.1f})" if device.type == "cpu" else "")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64])
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else f"cpu, {torch.get_num_threads()} threads"
    load = f", load average {os.getloadavg()[0]:.1f}" if hasattr(os, "getloadavg") else ""
    print(f"torch {torch.__version__}, {name}, float32, median of {args.repeats} runs{load}")
    for config in args.configs:
        encoder = ImageToSphereEncoder(**CONFIGS[config]).to(device)
        n_params = sum(p.numel() for p in encoder.parameters())
        n_cnn = sum(p.numel() for p in encoder.cnn.parameters())
        print(
            f"\n[{config}] {CONFIGS[config]}\n  parameters: {n_params:,} (CNN {n_cnn:,}, projection "
            f"{encoder.projection.weight.numel():,}); output map {encoder.map_size}x{encoder.map_size}"
        )
        for batch in args.batches:
            images = torch.rand(batch, *CONFIGS[config]["image_shape"], device=device)
            rotations = random_rotations(batch, dtype=torch.float32).to(device)

            def infer() -> None:
                with torch.no_grad():
                    encoder(images, rotations)

            def train_forward() -> None:
                encoder(images, rotations)

            def train_step() -> None:
                encoder.zero_grad(set_to_none=True)
                encoder(images, rotations).square().mean().backward()

            encoder.eval()
            t_eval = timed(infer, device, args.repeats)
            encoder.train()
            t_fwd = timed(train_forward, device, args.repeats)
            t_step = timed(train_step, device, args.repeats)
            print(
                f"  batch {batch:3d}: eval forward {_ms(t_eval, device)} | train forward {_ms(t_fwd, device)}"
                f" | train forward+backward {_ms(t_step, device)}"
            )


if __name__ == "__main__":
    main()
