"""Decode speed of the LeRobot reader against the HDF5 reader on the same episodes (frames/s).

Reads a robomimic file (``--hdf5``, e.g. written by ``isp generate``; default: a synthetic one
with smooth 84x84 images), exports it with ``isp export --format lerobot`` (AV1, LeRobot's
defaults), then decodes both into memory (``load_store``, no cache) ``--repeats`` times and prints
the best frames per second of each.

    .venv/bin/python benchmarks/bench_lerobot.py [--hdf5 demos.hdf5] [--repeats 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

from isp.data import DataConfig, write_robomimic_file
from isp.data.lerobot.writer import export_lerobot
from isp.data.store import load_store


def _synthetic(path: Path, demos: int, length: int, size: int) -> Path:
    write_robomimic_file(path, n_demos=demos, length=length, image_size=size, compression="gzip")
    with h5py.File(path, "r+") as f:  # smooth moving bands instead of noise: what cameras and codecs see
        for demo in f["data"].values():
            key = "obs/robot0_eye_in_hand_image"
            n = demo[key].shape[0]
            y, x = np.mgrid[0:size, 0:size] / size
            t = np.arange(n)[:, None, None, None] / n
            del demo[key]
            image = 127.5 + 90 * np.sin(2 * np.pi * (x[..., None] + 0.5 * y[..., None] + t + np.arange(3) / 3))
            demo.create_dataset(key, data=image.round().astype(np.uint8), compression="gzip", compression_opts=4)
    return path


def best_fps(config: DataConfig, repeats: int) -> tuple[float, int]:
    best, frames = 0.0, 0
    for _ in range(repeats):
        start = time.perf_counter()
        store = load_store(config)
        elapsed = time.perf_counter() - start
        frames = store.n_frames
        best = max(best, frames / elapsed)
    return best, frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hdf5", default=None, help="robomimic file to read (default: synthetic)")
    parser.add_argument("--demos", type=int, default=10)
    parser.add_argument("--length", type=int, default=150)
    parser.add_argument("--size", type=int, default=84)
    parser.add_argument("--fps", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(args.hdf5) if args.hdf5 else _synthetic(Path(tmp) / "demos.hdf5", args.demos, args.length, args.size)
        start = time.perf_counter()
        lerobot_dir = export_lerobot(src, Path(tmp) / "lerobot", fps=args.fps)
        export_s = time.perf_counter() - start
        h5_fps, frames = best_fps(DataConfig(path=src), args.repeats)
        lr_fps, _ = best_fps(DataConfig(path=lerobot_dir), args.repeats)
        size_h5 = src.stat().st_size
        size_lr = sum(p.stat().st_size for p in lerobot_dir.rglob("*") if p.is_file())
        print(f"{frames} frames ({src.name}); export to LeRobot {export_s:.1f} s")
        print(f"HDF5 (gzip)      {h5_fps:8.0f} frames/s   {size_h5 / 1e6:6.2f} MB")
        print(f"LeRobot (AV1)    {lr_fps:8.0f} frames/s   {size_lr / 1e6:6.2f} MB")


if __name__ == "__main__":
    main()
