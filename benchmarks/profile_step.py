"""Where a training step's time goes: the share of every part of a policy, and its FLOP/s.

One training step is split into

* data: the next batch from the run's own loader (decoding, windows, crop, augmentation; in the
  training process, ``train.num_workers=0`` as the ``cpu`` recipes run) and its move to the device;
* forward, per part of the network: for ISP the C8 CNN, the projection, the harmonics with the
  equivariance correction, the SO(3) convolutions and activations (image branch, proprioception
  and action embeddings, fusion), group sampling, the group-shared U-Net and the decoder; for other
  policies their top-level modules; "loss and glue" is what ``compute_loss`` does outside them
  (normalisation, noising, the local-frame lift, the MSE);
* backward, attributed to the same parts: every autograd node carries the sequence number of the
  forward op that made it, and that op sits inside one part's profiler range;
* optimiser (zero_grad and AdamW) and EMA.

Times are from ``torch.profiler`` over ``--steps`` steps after ``--warmup`` untimed ones (the
profiler adds a few percent to many small ops, so the total is printed beside an unprofiled
step's median time). FLOPs are counted per part with ``torch.utils.flop_counter``'s formulas
(forward and backward) on one step; each part's GFLOP/s is set against the dense fp32 matmul
rate measured in the same run.

``--trees OLD/src NEW/src`` instead times whole training steps under each source tree, in fresh
processes that take turns, and prints samples/s with the ratio (a before/after measurement on one
machine in one run; an older tree needs only the trainer's own functions).

    python benchmarks/profile_step.py --methods isp_so2:cpu isp_so3:cpu diffusion_policy:cpu --threads 2
    git worktree add /tmp/before HEAD~5
    python benchmarks/profile_step.py --trees /tmp/before/src src --threads 2 --steps 10 --rounds 3
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.profiler import ProfilerActivity, profile, record_function
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import flop_registry

from isp.data.synthetic import write_robomimic_file
from isp.train import distributed as dist_utils
from isp.train.config import build_run_config
from isp.train.learner import build_learner
from isp.train.run_data import load_run_data, make_train_loader, to_device

#: module path (below the policy) -> part name; the longest matching prefix wins
ISP_PARTS = {
    "sphere_encoder.cnn": "C8 CNN",
    "sphere_encoder.projection": "projection",
    "sphere_encoder": "harmonics + correction",
    "image_branch": "SO(3) convs + activations",
    "proprio_embedding": "SO(3) convs + activations",
    "fuse": "SO(3) convs + activations",
    "action_embedding": "SO(3) convs + activations",
    "action_conv": "SO(3) convs + activations",
    "sampler": "group sampling",
    "unet": "U-Net",
    "head": "decoder",
    "decoder": "decoder",
}
#: methods (module path . method) that run a part outside its module's forward
METHOD_PARTS = {"action_conv.sampled": "SO(3) convs + activations"}
GLUE = "loss and glue"
PREFIX = "part:"


def part_modules(policy: nn.Module) -> dict[str, str]:
    """Module path -> part name: :data:`ISP_PARTS` where they apply, else the policy's top-level children."""
    names = dict(policy.named_modules())
    parts = {path: part for path, part in ISP_PARTS.items() if path in names}
    for child, _ in policy.named_children():
        if not any(path == child or path.startswith(child + ".") for path in parts):
            parts[child] = child
    return parts


def instrument(
    policy: nn.Module, parts: dict[str, str], enter: Callable[[str], None], leave: Callable[[], None]
) -> Callable[[], None]:
    """Call ``enter(part)`` / ``leave()`` around every call of a part: the forward of a part module, or
    a method named in :data:`METHOD_PARTS`. Returns the function that removes the hooks."""

    def pre_hook(_module: nn.Module, _args: Any, part: str) -> None:
        enter(part)

    def post_hook(_module: nn.Module, _args: Any, _out: Any) -> None:
        leave()

    handles = []
    for path, part in parts.items():
        module = policy.get_submodule(path)
        handles += [
            module.register_forward_pre_hook(functools.partial(pre_hook, part=part)),
            module.register_forward_hook(post_hook),
        ]
    patched = []
    for path, part in METHOD_PARTS.items():
        owner_path, _, method = path.rpartition(".")
        if owner_path not in dict(policy.named_modules()):
            continue
        owner = policy.get_submodule(owner_path)
        original = getattr(owner, method)

        def wrapped(*args, original=original, part=part, **kwargs):
            enter(part)
            try:
                return original(*args, **kwargs)
            finally:
                leave()

        setattr(owner, method, wrapped)
        patched.append((owner, method))

    def remove() -> None:
        for handle in handles:
            handle.remove()
        for owner, method in patched:
            delattr(owner, method)

    return remove


class ProfilerRanges:
    """A ``torch.profiler`` range ``part:<name>`` around every part call (see :func:`instrument`)."""

    def __init__(self, policy: nn.Module, parts: dict[str, str]):
        self._open: list[Any] = []
        self.remove = instrument(policy, parts, self._enter, self._leave)

    def _enter(self, part: str) -> None:
        self._open.append(record_function(PREFIX + part))
        self._open[-1].__enter__()

    def _leave(self) -> None:
        self._open.pop().__exit__(None, None, None)


def attribute(events: list[Any], steps: int) -> dict[str, float]:
    """Seconds per step: the stages (``data``, ``forward``, ``backward``, ``optimiser``, ``EMA``) and
    their split over the parts (``forward/<part>``, ``backward/<part>``)."""

    def enclosing(event: Any) -> str | None:
        while event is not None:
            if event.name.startswith(PREFIX):
                return event.name[len(PREFIX) :]
            event = event.cpu_parent
        return None

    seq_part: dict[int, str] = {}
    for event in events:  # forward ops: the sequence number of the autograd node they make -> part
        if event.sequence_nr >= 0 and not event.name.startswith("autograd::"):
            part = enclosing(event.cpu_parent)
            if part is not None:
                seq_part.setdefault(event.sequence_nr, part)
    totals: dict[str, float] = defaultdict(float)
    for event in events:
        if event.name.startswith("stage:"):
            totals[event.name[len("stage:") :]] += event.cpu_time_total
        elif event.name.startswith(PREFIX):  # a range's own time: minus the part ranges nested in it
            nested = sum(child.cpu_time_total for child in _descendant_ranges(event))
            totals["forward/" + event.name[len(PREFIX) :]] += event.cpu_time_total - nested
        elif event.name.startswith("autograd::engine::evaluate_function"):
            totals["backward/" + seq_part.get(event.sequence_nr, GLUE)] += event.cpu_time_total
    for stage in ("forward", "backward"):
        split = sum(v for k, v in totals.items() if k.startswith(stage + "/") and k != f"{stage}/{GLUE}")
        totals[f"{stage}/{GLUE}"] = totals[stage] - split
    return {key: value / steps / 1e6 for key, value in totals.items()}


def _descendant_ranges(event: Any) -> list[Any]:
    """The outermost part ranges strictly inside ``event``."""
    found, stack = [], list(event.cpu_children)
    while stack:
        child = stack.pop()
        if child.name.startswith(PREFIX):
            found.append(child)
        else:
            stack.extend(child.cpu_children)
    return found


class PartFlops(TorchDispatchMode):
    """FLOPs per part, forward and backward (``torch.utils.flop_counter``'s formulas: matmuls and
    convolutions). A forward op is counted to the innermost part module running it; a backward op
    to the part of the forward op whose autograd node it runs (matched by sequence number)."""

    def __init__(self, policy: nn.Module, parts: dict[str, str]):
        super().__init__()
        self.flops: dict[str, int] = defaultdict(int)
        self._stack: list[str] = []
        self._seq_part: dict[int, str] = {}
        self.remove = instrument(policy, parts, self._stack.append, self._stack.pop)

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        node = torch._C._current_autograd_node()
        if node is not None:
            part = self._seq_part.get(node._sequence_nr(), GLUE)
        else:  # the node this op made (if any) has the latest sequence number
            part = self._stack[-1] if self._stack else GLUE
            self._seq_part.setdefault(torch._C._autograd._get_sequence_nr() - 1, part)
        formula = flop_registry.get(func._overloadpacket)
        if formula is not None:
            self.flops[part] += formula(*args, **kwargs, out_val=out)
        return out


def build(method: str, batch: int, workdir: Path) -> tuple[Any, Any, Any, torch.device]:
    """A run of ``method`` (``NAME:PRESET``) on a synthetic 10-demo file: learner, loader and device,
    as ``isp train`` builds them with the quick start's loader settings."""
    name, _, preset = method.partition(":")
    data = write_robomimic_file(workdir / f"{name}.hdf5", n_demos=10, length=(60, 80), image_size=96)
    overrides = {
        "train.batch_size": str(batch),
        "train.num_workers": "0",
        "train.device": "cpu",
        "data.val_fraction": "0",
    }
    if preset.startswith("cpu"):  # the cpu recipes see the centre 48 px of 96 px frames
        overrides["data.camera_crop"] = "48"
    config = build_run_config(name, data, preset=preset or None, overrides=overrides)
    ctx = dist_utils.DistContext()
    run_data = load_run_data(config.data, ctx, lambda message: None)
    device = torch.device("cpu")
    loader = make_train_loader(run_data.train, batch, config.train, ctx, device)
    learner = build_learner(config, run_data, device, total_steps=10_000)
    return learner, loader, config, device


class StepRunner:
    """One training step of a built run, as the trainer takes it, split into named stages."""

    def __init__(self, method: str, batch: int, workdir: Path):
        learner, self.loader, _, self.device = build(method, batch, workdir)
        self.policy, self.optimizer, self.ema = learner.policy, learner.optimizer, learner.ema
        self._batches = iter(())
        self.policy.train()

    def next_batch(self) -> Any:
        try:
            return next(self._batches)
        except StopIteration:
            self._batches = iter(self.loader)
            return next(self._batches)

    def step(self, stage: Callable[[str], Any] = lambda name: contextlib.nullcontext()) -> None:
        with stage("data"):
            batch = to_device(self.next_batch(), self.device)
        with stage("forward"):
            loss = self.policy.compute_loss(batch)
        with stage("backward"):
            loss.backward()
        with stage("optimiser"):
            self.optimizer.step()
            self.optimizer.zero_grad(set_to_none=True)
        with stage("EMA"):
            if self.ema is not None:
                self.ema.update(self.policy)

    def median_step_s(self, steps: int, warmup: int) -> float:
        for _ in range(warmup):
            self.step()
        times = []
        for _ in range(steps):
            start = time.perf_counter()
            self.step()
            times.append(time.perf_counter() - start)
        return statistics.median(times)


def profile_method(
    method: str, batch: int, steps: int, warmup: int, workdir: Path
) -> tuple[dict[str, float], dict[str, int], float]:
    """(seconds per step of every stage and part, FLOPs per part, unprofiled median step seconds)."""
    runner = StepRunner(method, batch, workdir)
    step_s = runner.median_step_s(steps, warmup)
    parts = part_modules(runner.policy)
    ranges = ProfilerRanges(runner.policy, parts)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(steps):
            runner.step(lambda name: record_function("stage:" + name))
    ranges.remove()
    shares = attribute(list(prof.events()), steps)
    counter = PartFlops(runner.policy, parts)
    batch_ = to_device(runner.next_batch(), runner.device)
    with counter:
        runner.policy.compute_loss(batch_).backward()
    counter.remove()
    runner.optimizer.zero_grad(set_to_none=True)
    return shares, dict(counter.flops), step_s


def compare_trees(trees: list[str], methods: list[str], rounds: int, args: argparse.Namespace) -> None:
    """Median training-step time of every method under each source tree (``PYTHONPATH``), the trees
    taking turns in ``rounds`` rounds in fresh processes; prints samples/s and the ratio to the first."""
    results: dict[tuple[str, str], list[float]] = defaultdict(list)
    for _ in range(rounds):
        for tree in trees:
            command = [
                sys.executable,
                __file__,
                "--time-only",
                "--methods",
                *methods,
                "--batch",
                str(args.batch),
                "--steps",
                str(args.steps),
                "--warmup",
                str(args.warmup),
            ]
            if args.threads:
                command += ["--threads", str(args.threads)]
            out = subprocess.run(
                command, env={**os.environ, "PYTHONPATH": tree}, check=True, capture_output=True, text=True
            ).stdout
            for method, seconds in json.loads(out.strip().splitlines()[-1]).items():
                results[tree, method].append(seconds)
    print(
        f"\nbatch {args.batch}; median step of {args.steps} after {args.warmup}, best of {rounds} alternating rounds; samples/s\n"
    )
    print("| method | " + " | ".join(trees) + " | ratio |")
    print("|---|" + "---|" * (len(trees) + 1))
    for method in methods:
        best = [min(results[tree, method]) for tree in trees]
        cells = [f"{args.batch / t:.1f} ({t * 1e3:.0f} ms)" for t in best]
        print(f"| {method} | " + " | ".join(cells) + f" | {best[0] / best[-1]:.2f}x |")


def print_table(
    method: str, shares: dict[str, float], flops: dict[str, int], step_s: float, peak: float, batch: int
) -> None:
    profiled = shares["data"] + shares["forward"] + shares["backward"] + shares["optimiser"] + shares["EMA"]
    print(
        f"\n### {method}, batch {batch}: {step_s * 1e3:.0f} ms a step unprofiled ({batch / step_s:.0f} samples/s), "
        f"{profiled * 1e3:.0f} ms profiled\n"
    )
    print("| part | forward ms | backward ms | share of the step | GFLOP (fwd + bwd) | GFLOP/s (% of matmul peak) |")
    print("|---|---|---|---|---|---|")
    names = sorted(
        {k.split("/", 1)[1] for k in shares if "/" in k},
        key=lambda n: -(shares.get(f"forward/{n}", 0) + shares.get(f"backward/{n}", 0)),
    )
    for name in names:
        f, b = shares.get(f"forward/{name}", 0.0), shares.get(f"backward/{name}", 0.0)
        gflop = flops.get(name, 0) / 1e9
        rate = gflop / (f + b) if f + b > 0 else 0.0
        print(
            f"| {name} | {f * 1e3:.1f} | {b * 1e3:.1f} | {100 * (f + b) / profiled:.1f}% | {gflop:.2f} | "
            f"{rate:.1f} ({100 * rate * 1e9 / peak:.0f}%) |"
        )
    for name in ("optimiser", "EMA", "data"):
        print(f"| {name} | {shares[name] * 1e3:.1f} | - | {100 * shares[name] / profiled:.1f}% | - | - |")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--methods", nargs="+", default=["isp_so2:cpu", "isp_so3:cpu", "diffusion_policy:cpu"])
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--steps", type=int, default=5, help="profiled (and timed) steps")
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument(
        "--trees",
        nargs="+",
        default=None,
        metavar="SRC",
        help="compare training-step times of these source trees (PYTHONPATH), e.g. an old checkout's src first",
    )
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds of --trees")
    parser.add_argument("--time-only", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.trees:
        compare_trees(args.trees, args.methods, args.rounds, args)
        return 0
    if args.time_only:
        with tempfile.TemporaryDirectory() as tmp:
            print(
                json.dumps(
                    {
                        m: StepRunner(m, args.batch, Path(tmp)).median_step_s(args.steps, args.warmup)
                        for m in args.methods
                    }
                )
            )
        return 0
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from compare_speed import matmul_rate

    peak = matmul_rate(torch.device("cpu"))
    print(
        f"CPU, {torch.get_num_threads()} threads; torch {torch.__version__}; fp32 matmul 2048^3: {peak / 1e9:.1f} GFLOP/s"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for method in args.methods:
            shares, flops, step_s = profile_method(method, args.batch, args.steps, args.warmup, Path(tmp))
            print_table(method, shares, flops, step_s, peak, args.batch)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
