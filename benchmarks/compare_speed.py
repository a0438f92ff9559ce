"""Speed of every policy against Diffusion Policy, in one run on one machine.

For each method at one preset (default sizes, or ``--preset tiny`` / ``small``, or per method as
``NAME:PRESET``; methods without that preset are skipped): parameter count, FLOPs per prediction
and per training sample, ``predict_action`` latency at batch 1 (diffusion policies with DDIM, 16
steps), one training step (forward, backward, AdamW) at ``--batch`` (64 by default), each as a
ratio to Diffusion Policy, and the achieved FLOP/s (FLOPs counted by ``torch.utils.flop_counter.FlopCounterMode``
in the untimed warm-up run) against the dense fp32 matmul rate measured in the same run.

    python benchmarks/compare_speed.py                      # default sizes, batch 64
    python benchmarks/compare_speed.py --preset tiny
    python benchmarks/compare_speed.py --batch 8 --methods diffusion_policy isp_so2
    python benchmarks/compare_speed.py --batch 32 --methods diffusion_policy:cpu isp_so3:cpu isp_so3:cpu_light

Images are fed at 84x84 (the dataset's size; the policies crop them). Times are medians of
``--repeats`` runs after one warm-up run.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch
from torch.utils.flop_counter import FlopCounterMode

import isp
from isp.errors import ConfigError
from isp.geometry.rotations import matrix_to_quat, random_rotations
from isp.policies.base import Policy, policy_class, policy_names
from isp.train.learner import make_optimizer

ORDER = ["diffusion_policy", "isp_so3", "isp_so2", "equidiff", "act"]


def make_batch(policy: Policy, B: int, device: torch.device, generator: torch.Generator) -> dict:
    c = policy.config
    T, H = c.n_obs_steps, c.horizon
    center = torch.tensor(c.workspace_center)
    obs = {
        "image": torch.randint(0, 256, (B, T, 3, 84, 84), generator=generator, dtype=torch.uint8),
        "eef_pos": torch.randn(B, T, 3, generator=generator) * 0.1 + center,
        "eef_quat": matrix_to_quat(random_rotations(B * T, generator).float()).reshape(B, T, 4),
        "gripper_qpos": torch.rand(B, T, 2, generator=generator) * 0.04,
    }
    rot = random_rotations(B * H, generator).float().reshape(B, H, 3, 3)
    action = torch.cat(
        [
            torch.randn(B, H, 3, generator=generator) * 0.1 + center,
            rot[..., 0],
            rot[..., 1],
            torch.rand(B, H, 1, generator=generator),
        ],
        -1,
    )
    return {"obs": {k: v.to(device) for k, v in obs.items()}, "action": action.to(device)}


def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn: Callable[[], object], repeats: int, device: torch.device) -> tuple[float, int]:
    """(median seconds over ``repeats`` runs, FLOPs of one run counted in the warm-up run)."""
    counter = FlopCounterMode(display=False)
    with counter:
        fn()
    synchronize(device)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        synchronize(device)
        times.append(time.perf_counter() - start)
    return statistics.median(times), counter.get_total_flops()


def matmul_rate(device: torch.device, n: int = 2048, repeats: int = 5) -> float:
    """Dense fp32 matmul FLOP/s (n x n @ n x n), best of ``repeats``."""
    a = torch.randn(n, n, device=device)
    b = torch.randn(n, n, device=device)
    a @ b
    synchronize(device)
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        a @ b
        synchronize(device)
        best = min(best, time.perf_counter() - start)
    return 2 * n**3 / best


def time_policy(policy: Policy, batch: int, repeats: int, device: torch.device) -> dict:
    """``predict_action`` at batch 1 with the policy's own sampler and one training step (forward,
    backward, AdamW) at ``batch``: seconds (median of ``repeats``) and FLOPs of each."""
    generator = torch.Generator().manual_seed(0)
    policy.eval()
    obs1 = make_batch(policy, 1, device, generator)["obs"]
    row = {}
    row["infer_s"], row["infer_flops"] = timed(lambda: policy.predict_action(obs1), repeats, device)
    policy.train()
    train_batch = make_batch(policy, batch, device, generator)
    optimiser = make_optimizer(policy.parameters(), lr=1e-4, betas=(0.95, 0.999), weight_decay=1e-6)

    def step() -> None:
        optimiser.zero_grad(set_to_none=True)
        policy.compute_loss(train_batch).backward()
        optimiser.step()

    row["train_s"], row["train_flops"] = timed(step, repeats, device)
    return row


def bench_method(name: str, preset: str | None, batch: int, repeats: int, device: torch.device) -> dict:
    """:func:`time_policy` of ``name`` at ``preset``, diffusion policies sampling with DDIM, 16 steps."""
    torch.manual_seed(0)
    policy = isp.make_policy(name, preset).to(device)
    row = {
        "method": name if preset is None else f"{name}:{preset}",
        "name": name,
        "params": sum(p.numel() for p in policy.parameters()),
    }
    if hasattr(policy, "set_sampler"):
        policy.set_sampler("ddim", 16)
    return {**row, **time_policy(policy, batch, repeats, device)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--preset", default=None, help="preset of every method (default: the default sizes)")
    parser.add_argument("--batch", type=int, default=64, help="training batch size (default 64)")
    parser.add_argument("--repeats", type=int, default=2, help="timed runs after the warm-up (median)")
    parser.add_argument(
        "--methods",
        nargs="+",
        default=None,
        help=f"subset of {', '.join(ORDER)}, each optionally NAME:PRESET (default: --preset)",
    )
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    methods = [(name, preset or args.preset) for name, _, preset in (m.partition(":") for m in args.methods or ORDER)]
    unknown = sorted({name for name, _ in methods} - set(policy_names()))
    if unknown:
        parser.error(f"unknown methods {unknown}; known: {', '.join(policy_names())}")
    peak = matmul_rate(device)
    label = torch.cuda.get_device_name(device) if device.type == "cuda" else f"CPU, {torch.get_num_threads()} threads"
    print(f"device: {label}; torch {torch.__version__}; fp32 matmul 2048^3: {peak / 1e9:.1f} GFLOP/s")
    print(
        f"preset: {args.preset or 'default'} (unless a method names one); predict_action at batch 1 (DDIM 16); training step at batch {args.batch}; median of {args.repeats}\n"
    )
    rows = []
    for name, preset in methods:
        try:
            policy_class(name)
            rows.append(bench_method(name, preset, args.batch, args.repeats, device))
        except ConfigError as exc:
            print(f"skipped {name}: {exc}")
            continue
        r = rows[-1]
        print(f"  measured {r['method']}: infer {r['infer_s']:.3f} s, train {r['train_s']:.3f} s", flush=True)
    base = next((r for r in rows if r["name"] == "diffusion_policy"), None)
    print()
    print(
        "| method | params (M) | predict_action (s) | vs DP | GFLOP / prediction | GFLOP/s (% peak) | train step (s) | vs DP "
        "| training GFLOP / sample | GFLOP/s (% peak) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        vs_i = f"{r['infer_s'] / base['infer_s']:.2f}x" if base else "-"
        vs_t = f"{r['train_s'] / base['train_s']:.2f}x" if base else "-"
        rate_i = r["infer_flops"] / r["infer_s"]
        rate_t = r["train_flops"] / r["train_s"]
        print(
            f"| {r['method']} | {r['params'] / 1e6:.2f} | {r['infer_s']:.3f} | {vs_i} | {r['infer_flops'] / 1e9:.2f} "
            f"| {rate_i / 1e9:.1f} ({100 * rate_i / peak:.0f}%) | {r['train_s']:.3f} | {vs_t} | {r['train_flops'] / args.batch / 1e9:.3f} "
            f"| {rate_t / 1e9:.1f} ({100 * rate_t / peak:.0f}%) |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
