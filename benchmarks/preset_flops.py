"""Parameters and FLOPs of the ISP presets against the paper's sizes (and Diffusion Policy); prints a table.

Per policy and preset ("paper" = the config defaults): parameters; training GFLOP per sample, one
``compute_loss`` and its backward at batch 2, halved; inference GFLOP of one ``predict_action`` at
batch 1 with the config's sampler (DDIM 16: the observation encoded once, 16 denoiser steps); and
the paper config's FLOPs over the row's, training and inference. FlopCounterMode counts matmuls and
convolutions from shapes alone, so by default the policies run on the meta device (no arithmetic, no
memory: seconds for the whole table); ``--device cpu`` computes for real and gives the same counts.

    .venv/bin/python benchmarks/preset_flops.py
"""

from __future__ import annotations

import argparse

import torch
from bench_isp import count, gflop, make_batch

import isp

#: (policy, preset); None, the paper's sizes, comes first for each policy: the ratios divide by it
ROWS: tuple[tuple[str, str | None], ...] = (
    ("isp_so3", None),
    ("isp_so3", "light"),
    ("isp_so3", "small"),
    ("isp_so3", "cpu"),
    ("isp_so3", "cpu_light"),
    ("isp_so2", None),
    ("isp_so2", "light"),
    ("isp_so2", "small"),
    ("isp_so2", "cpu"),
    ("isp_so2", "cpu_light"),
    ("diffusion_policy", None),
    ("diffusion_policy", "small"),
    ("diffusion_policy", "cpu"),
)


def measure(name: str, preset: str | None, device: torch.device) -> tuple[int, float, float]:
    """Parameters, training GFLOP per sample and inference GFLOP per predict_action of one preset."""
    torch.manual_seed(0)
    policy = isp.make_policy(name, preset)
    parameters = count(policy)
    policy = policy.to(device)
    generator = torch.Generator().manual_seed(0)
    batch = make_batch(policy.train(), 2, device, generator)
    train = gflop(lambda: policy.compute_loss(batch).backward()) / 2
    obs = make_batch(policy.eval(), 1, device, generator)["obs"]
    return parameters, train, gflop(lambda: policy.predict_action(obs))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="meta", help="meta (shapes only, the default) or cpu / cuda")
    args = parser.parse_args()
    device = torch.device(args.device)
    print(
        f"{'policy':<17} {'preset':<7} {'params':>8} {'train GFLOP':>12} {'paper/this':>10} "
        f"{'predict GFLOP':>14} {'paper/this':>10}"
    )
    paper: dict[str, tuple[float, float]] = {}
    for name, preset in ROWS:
        parameters, train, infer = measure(name, preset, device)
        if preset is None:
            paper[name] = (train, infer)
        print(
            f"{name:<17} {preset or 'paper':<7} {parameters / 1e6:>7.2f}M {train:>12.2f} {paper[name][0] / train:>9.2f}x "
            f"{infer:>14.2f} {paper[name][1] / infer:>9.2f}x",
            flush=True,
        )


if __name__ == "__main__":
    main()
