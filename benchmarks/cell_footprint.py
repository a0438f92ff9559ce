"""What one study cell holds in memory and on disk, per method at a preset (default: the paper's sizes).

    python benchmarks/cell_footprint.py                       # the paper protocol's 5 methods, batch 64, CPU
    python benchmarks/cell_footprint.py --device cuda         # the same on a GPU
    python benchmarks/cell_footprint.py --methods isp_so2 --preset cpu --batch 32

For each method, in a fresh process of its own: the parameters; the tensor bytes of one checkpoint
(``model.safetensors``: the deploy weights; ``training_state.safetensors``: the raw weights, the EMA
weights and AdamW's two moments, as the trainer writes them) and of a cell's ``latest`` plus
``train.top_k`` (3) best checkpoints; and the peak memory of the first training step (forward,
backward, AdamW, the EMA update; it allocates the gradients and AdamW's moments) at ``--batch``. On
CUDA the peak is ``torch.cuda.max_memory_allocated`` (the CUDA context, about half a GB, and the
allocator's slack come on top); on the CPU it is what the process held before the step (weights,
EMA, batch) plus how far its peak resident memory grew over the step, an estimate of what the same
tensors take on a GPU (CPU kernels may keep other temporaries than CUDA's).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
METHODS = ["isp_so3", "isp_so2", "diffusion_policy", "equidiff", "act"]


def tensor_bytes(tensors) -> int:
    return sum(t.numel() * t.element_size() for t in tensors)


def _tensors(value):
    """The tensors of a nested dict/list batch."""
    import torch

    if torch.is_tensor(value):
        yield value
    elif isinstance(value, dict):
        for item in value.values():
            yield from _tensors(item)
    elif isinstance(value, (list, tuple)):
        for item in value:
            yield from _tensors(item)


def measure(name: str, preset: str | None, batch: int, device_name: str) -> dict:
    """One method in this process: parameters, checkpoint bytes, peak memory of a training step."""
    import torch

    sys.path.insert(0, str(HERE))
    from compare_speed import make_batch

    import isp
    from isp.policies.ema import EMA
    from isp.train.learner import make_optimizer

    device = torch.device(device_name)
    torch.manual_seed(0)
    policy = isp.make_policy(name, preset).to(device)
    ema = EMA(policy)
    optimiser = make_optimizer(policy.parameters(), lr=1e-4, betas=(0.95, 0.999), weight_decay=1e-6)
    train_batch = make_batch(policy, batch, device, torch.Generator().manual_seed(0))
    # what the process holds before the step: the weights, the EMA copy, the batch
    held = (
        tensor_bytes(policy.state_dict().values())
        + tensor_bytes(ema.state_dict().values())
        + tensor_bytes(t for t in _tensors(train_batch))
    )
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    if device.type == "cuda":
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
    policy.train()
    for _ in range(1):  # the first step allocates the gradients and AdamW's moments: the peak
        optimiser.zero_grad(set_to_none=True)
        policy.compute_loss(train_batch).backward()
        optimiser.step()
        ema.update(policy)
    if device.type == "cuda":
        torch.cuda.synchronize()
        peak = torch.cuda.max_memory_allocated()  # counts what was held before the step
    else:
        peak = held + resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 - rss_before
    weights = tensor_bytes(policy.state_dict().values())
    moments = tensor_bytes(t for state in optimiser.state.values() for t in state.values() if torch.is_tensor(t))
    checkpoint = weights + (2 * weights + moments)  # model.safetensors + training_state.safetensors
    return {
        "method": name if preset is None else f"{name}:{preset}",
        "params": sum(p.numel() for p in policy.parameters()),
        "checkpoint_bytes": checkpoint,
        "cell_checkpoints_bytes": 4 * checkpoint,
        "step_peak_bytes": peak,
        "device": device_name,
        "batch": batch,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--methods", nargs="+", default=METHODS)
    parser.add_argument("--preset", default=None, help="preset of every method (default: the paper's sizes)")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--one", action="store_true", help=argparse.SUPPRESS)  # the child process's mode
    args = parser.parse_args()
    if args.one:
        print(json.dumps(measure(args.methods[0], args.preset, args.batch, args.device)))
        return 0
    print(
        f"| method | parameters | one checkpoint | latest + 3 best | peak of a training step at batch {args.batch} "
        f"({args.device}) |\n|---|---|---|---|---|"
    )
    for name in args.methods:
        command = [
            sys.executable,
            __file__,
            "--one",
            "--methods",
            name,
            "--batch",
            str(args.batch),
            "--device",
            args.device,
        ]
        if args.preset is not None:
            command += ["--preset", args.preset]
        row = json.loads(subprocess.run(command, check=True, capture_output=True, text=True).stdout.splitlines()[-1])
        print(
            f"| {row['method']} | {row['params'] / 1e6:.1f} M | {row['checkpoint_bytes'] / 2**20:.0f} MiB | "
            f"{row['cell_checkpoints_bytes'] / 2**20:.0f} MiB | {row['step_peak_bytes'] / 2**30:.2f} GiB |",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
