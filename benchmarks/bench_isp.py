"""Benchmark ISP-SO(3) / ISP-SO(2): parameter counts and CPU/GPU timings (prints a table).

For each variant and size: parameters (total, U-Net, encoder), policy construction, the
observation encoder (``encode_obs``, batch 1), one denoiser step (``denoise_with_cond``, batch 1),
``predict_action`` at batch 1 with DDIM 16 and DDPM 100 steps, and one training step (loss,
backward, AdamW step) at batch 8 and 64. Times are the best of ``--repeats`` runs after one
warm-up run. ``--quick`` skips DDPM 100 and the batch-64 training step at the default and
``light`` sizes (minutes each on a 2-core CPU) and runs one repeat. FLOPs of every preset side by
side: ``benchmarks/preset_flops.py``.

``--sampling`` measures only the latency of few-step sampling: ``predict_action`` at batch 1 (the
observation encoded once, then the sampler's network calls) with DDIM 16 and 8 steps and flow
matching with Euler at 1, 2, 4, 8 steps and midpoint (two calls a step) at 1, 2, 4, in ms per chunk
and as a ratio to DDIM 16, at the ``cpu`` presets unless ``--sizes`` says otherwise. The flow policy
is the diffusion policy's network (same seed, same weights) under ``objective=flow_matching``; the
configurations take turns within every round, so a load that changes during the run shifts all of
them alike, and each figure is the median over ``--repeats`` rounds after one warm-up round.

    .venv/bin/python benchmarks/bench_isp.py                         # everything
    .venv/bin/python benchmarks/bench_isp.py --quick --variants isp_so3 --sizes default
    .venv/bin/python benchmarks/bench_isp.py --device cuda
    .venv/bin/python benchmarks/bench_isp.py --sampling --repeats 5             # cpu presets
    .venv/bin/python benchmarks/bench_isp.py --sampling --sizes cpu default     # and the paper's sizes
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch
from torch.utils.flop_counter import FlopCounterMode

import isp
from isp.geometry.rotations import matrix_to_quat, random_rotations


def best_time(fn: Callable[[], object], repeats: int, sync: Callable[[], None]) -> float:
    fn()
    sync()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - start)
    return min(times)


def make_batch(policy, B: int, device: torch.device, generator: torch.Generator) -> dict:
    c = policy.config
    T = c.n_obs_steps
    C, H, W = c.image_shape
    obs = {
        "image": torch.randint(0, 256, (B, T, C, H + 8, W + 8), generator=generator, dtype=torch.uint8),
        "eef_pos": torch.tensor(c.workspace_center) + 0.1 * torch.randn(B, T, 3, generator=generator),
        "eef_quat": matrix_to_quat(random_rotations(B * T, generator).float()).reshape(B, T, 4),
        "gripper_qpos": 0.04 * torch.rand(B, T, 2, generator=generator),
    }
    action = torch.randn(B, c.horizon, 10, generator=generator)
    action[..., :3] = action[..., :3] * 0.1 + torch.tensor(c.workspace_center)
    return {"obs": {k: v.to(device) for k, v in obs.items()}, "action": action.to(device)}


def gflop(fn: Callable[[], object]) -> float:
    """Floating-point operations of one call (matmuls and convolutions, as torch counts them), in G."""
    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops() / 1e9


def count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def run(variant: str, size: str, args: argparse.Namespace) -> None:
    device = torch.device(args.device)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    preset = None if size == "default" else size
    heavy = size != "tiny"
    repeats = 1 if args.quick else args.repeats
    generator = torch.Generator().manual_seed(0)

    torch.manual_seed(0)
    start = time.perf_counter()
    policy = isp.make_policy(variant, preset).to(device)
    build = time.perf_counter() - start
    unet = count(policy.unet)
    total = count(policy)
    print(
        f"\n{variant} [{size}] |H| = {len(policy.symmetry_group())}, |S| = {policy.n_elements}, "
        f"n_obs_steps = {policy.config.n_obs_steps}, device = {device}, threads = {torch.get_num_threads()}"
    )
    print(
        f"  parameters: total {total / 1e6:.2f} M, U-Net {unet / 1e6:.2f} M, encoder + embeddings {(total - unet) / 1e6:.2f} M"
    )
    print(f"  construction: {build:.2f} s")

    policy.eval()
    batch1 = make_batch(policy, 1, device, generator)
    with torch.no_grad():
        obs = policy.normalize_obs(batch1["obs"])
        t_enc = best_time(lambda: policy.encode_obs(obs), repeats, sync)
        cond = policy.encode_obs(obs)
        noisy = torch.randn(1, policy.config.horizon, 10, device=device)
        k = torch.tensor([50], device=device)
        t_step = best_time(lambda: policy.denoise_with_cond(cond, noisy, k), repeats, sync)
        f_enc = gflop(lambda: policy.encode_obs(obs))
        f_step = gflop(lambda: policy.denoise_with_cond(cond, noisy, k))
        f_unet = gflop(
            lambda: policy.unet(
                torch.randn(policy.n_elements, policy.config.horizon, policy.config.action_channels, device=device),
                k.expand(policy.n_elements),
                cond.flatten(0, 1),
            )
        )
    print(f"  encoder (encode_obs, batch 1): {t_enc * 1e3:.1f} ms  [{f_enc:.2f} GFLOP, {f_enc / t_enc:.0f} GFLOP/s]")
    print(
        f"  one denoiser step (batch 1): {t_step * 1e3:.1f} ms  [{f_step:.2f} GFLOP, of which U-Net {f_unet:.2f}; "
        f"{f_step / t_step:.0f} GFLOP/s]"
    )
    for sampler, steps in (("ddim", 16), ("ddpm", 100)):
        if sampler == "ddpm" and heavy and args.quick:
            print(f"  predict_action {sampler.upper()} {steps} (batch 1): skipped (--quick); about {steps} x one step")
            continue
        policy.set_sampler(sampler, steps)
        t = best_time(lambda: policy.predict_action(batch1["obs"]), repeats, sync)
        print(f"  predict_action {sampler.upper()} {steps} (batch 1): {t:.3f} s")
    policy.set_sampler("ddim", 16)

    policy.train()
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-4, betas=(0.95, 0.999), weight_decay=1e-6)
    for B in (8, 64):
        if B == 64 and heavy and args.quick:
            print(f"  training step (batch {B}): skipped (--quick)")
            continue
        batch = make_batch(policy, B, device, generator)

        def step() -> None:
            optimizer.zero_grad(set_to_none=True)
            policy.compute_loss(batch).backward()
            optimizer.step()

        t = best_time(step, 1 if B == 64 and heavy else repeats, sync)
        f = gflop(step)
        print(f"  training step (batch {B}): {t:.2f} s  [{f:.0f} GFLOP forward + backward, {f / t:.0f} GFLOP/s]")


#: (objective, sampler, steps) of the ``--sampling`` table; DDIM 16 (the paper's) is the reference
SAMPLING = [
    ("diffusion", "ddim", 16),
    ("diffusion", "ddim", 8),
    *[("flow_matching", "euler", n) for n in (1, 2, 4, 8)],
    *[("flow_matching", "midpoint", n) for n in (1, 2, 4)],
]


def sampling_latency(variant: str, size: str, args: argparse.Namespace) -> list[dict]:
    """ms per chunk of ``predict_action`` (batch 1) for every row of :data:`SAMPLING`, interleaved."""
    device = torch.device(args.device)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    preset = None if size == "default" else size
    policies = {}
    for objective in ("diffusion", "flow_matching"):
        torch.manual_seed(0)
        policies[objective] = isp.make_policy(variant, preset, objective=objective).to(device).eval()
    obs = make_batch(policies["diffusion"], 1, device, torch.Generator().manual_seed(0))["obs"]
    times: dict[tuple[str, str, int], list[float]] = {row: [] for row in SAMPLING}
    with torch.no_grad():
        for round_ in range(args.repeats + 1):  # round 0 warms up
            for row in SAMPLING:
                objective, sampler, steps = row
                policy = policies[objective]
                policy.set_sampler(sampler, steps)
                sync()
                start = time.perf_counter()
                policy.predict_action(obs)
                sync()
                if round_:
                    times[row].append(time.perf_counter() - start)
    reference = statistics.median(times[SAMPLING[0]])
    return [
        {
            "policy": f"{variant} [{size}]",
            "sampler": sampler,
            "steps": steps,
            "calls": steps * (2 if sampler == "midpoint" else 1),
            "ms": 1e3 * statistics.median(t),
            "ratio": statistics.median(t) / reference,
        }
        for (_, sampler, steps), t in times.items()
    ]


def print_sampling_table(rows: list[dict], args: argparse.Namespace) -> None:
    print(
        f"\npredict_action at batch 1, device {args.device}, threads {torch.get_num_threads()}, "
        f"median of {args.repeats} interleaved rounds"
    )
    print("| policy | sampler | steps | network calls | ms per chunk | vs DDIM 16 |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['policy']} | {r['sampler']} | {r['steps']} | {r['calls']} | {r['ms']:.1f} | {r['ratio']:.2f}x |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--variants", nargs="+", default=["isp_so3", "isp_so2"], choices=["isp_so3", "isp_so2"])
    parser.add_argument(
        "--sizes",
        nargs="+",
        default=None,
        choices=["default", "light", "tiny", "cpu"],
        help="presets (default: default and tiny; cpu with --sampling)",
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's choice)")
    parser.add_argument(
        "--quick", action="store_true", help="skip DDPM 100 and batch 64 at the default and light sizes; 1 repeat"
    )
    parser.add_argument(
        "--sampling",
        action="store_true",
        help="only the sampling-latency table: DDIM 16 / 8 against flow matching at 1-8 steps",
    )
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    sizes = args.sizes or (["cpu"] if args.sampling else ["default", "tiny"])
    if args.sampling:
        rows = []
        for variant in args.variants:
            for size in sizes:
                rows += sampling_latency(variant, size, args)
                print(f"  measured {variant} [{size}]", flush=True)
        print_sampling_table(rows, args)
        return
    for variant in args.variants:
        for size in sizes:
            run(variant, size, args)


if __name__ == "__main__":
    main()
