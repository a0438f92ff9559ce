"""``isp quickstart``: demos -> a small ISP policy trained on the CPU -> evaluation -> report.

Nothing is downloaded: the scripted expert of the ``lift`` task writes 50 demonstrations
(seeds 0-49, 96x96 eye-in-hand images of which the policy sees the centre 48x48: the cube twice as
large as in a 48 px frame, at the cost of a 94 degree instead of a 130 degree view), ISP-SO(2)
(``isp_so2``, preset ``cpu``: the full ISP network at CPU widths, predicting the clean chunk
relative to the current pose; with 8 group elements it is cheaper to train than ISP-SO(3), which
has 60) trains for 1,250 steps (``--steps``; ``--minutes``, default 9, caps the training time on a
slow machine) without the rotation augmentation (a CPU budget is spent on fitting the demos), from
the last image and gripper state alone: the encoder does not see where the hand is
(``observed_position="none"``), because in these demos the hand's position a few steps in tells
where the cube is and a policy that learns that shortcut never learns to find the cube in the image.
The C8 CNN has two poolings instead of three (a 9x9 map onto the 400-point nside-8 hemisphere, at
the paper's lmax 6) and a per-field GroupNorm before each ReLU (``encoder_field_norm``):
without it the 2-field CNN's scale at initialisation differs by 1000x between training seeds and
whole fields are dead, which made the outcome a coin flip of the seed. The EMA policy is evaluated
on 50 held-out seeded episodes of the task's horizon (400 steps, so a missed grasp can be retried;
seeds 100000-100049) in 2 simulator workers. Each stage prints what it
does and how long it took. A step budget rather than a time budget makes the run the same on every
machine (in development runs longer training did not score higher). On an idle 2-core machine it
takes 8-11 minutes (docs/findings.md, "The quick start, per training seed and machine").

Layout: ``OUT/data/lift_<N>demos.hdf5`` and the run directory ``OUT/run`` (see ``isp train``).
Re-running with the same ``--out`` reuses the demos and refuses to overwrite the run.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from isp.errors import ConfigError

TASK = "lift"
POLICY = "isp_so2"
PRESET = "cpu"
IMAGE_SIZE = 96  # rendered; the policy sees the centre CROP x CROP
CROP = 48
STEPS = 1250


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="runs/quickstart", help="output directory (default runs/quickstart)")
    parser.add_argument("--demos", type=int, default=50, help="scripted-expert demos to generate (default 50)")
    parser.add_argument("--steps", type=int, default=STEPS, help=f"training steps (default {STEPS})")
    parser.add_argument("--minutes", type=float, default=9.0, help="cap on the training time in minutes (default 9)")
    parser.add_argument("--episodes", type=int, default=50, help="evaluation episodes (default 50)")
    parser.add_argument("--workers", type=int, default=2, help="simulator worker processes (default 2)")
    parser.add_argument("--seed", type=int, default=0, help="training seed: initialisation, data order (default 0)")
    parser.add_argument("--device", default="cpu", help="torch device (default cpu)")


def quickstart_overrides(minutes: float, episodes: int, workers: int, steps: int = STEPS) -> dict[str, str]:
    """The CPU run of the ``cpu`` preset: ``steps`` optimiser steps (at most ``minutes``), constant lr
    after a short warm-up, no rotation augmentation, the centre 48x48 of the 96 px frames, evaluation
    only at the end over the task's horizon."""
    from isp.sim.tasks import task_spec

    return {
        "train.max_steps": str(steps),
        "train.batch_size": "32",
        "train.lr": "1e-3",
        "train.lr_scheduler": "constant_with_warmup",
        "train.lr_warmup_steps": "30",
        "train.epochs": "1000",
        "train.time_limit_min": str(minutes),
        "train.num_workers": "0",
        "train.checkpoint_every": "5",
        "train.rollout_every": "1000",
        "train.n_eval_episodes": str(episodes),
        "train.eval_workers": str(workers),
        "train.eval_videos": "2",
        "train.eval_horizon": str(task_spec(TASK).horizon),
        "train.log_every": "5",
        "train.action_error_every": "2",  # the report's action-error curve (about 5 s a point)
        "data.val_fraction": "0.1",
        "data.rotation_augmentation": "false",
        "data.camera_crop": str(CROP),
    }


def run(args: argparse.Namespace) -> int:
    from isp.sim.generate import generate
    from isp.train.config import build_run_config
    from isp.train.rundir import check_new_run_dir
    from isp.train.trainer import train

    if args.demos < 2:
        raise ConfigError(f"--demos must be >= 2 (one is held out for validation), got {args.demos}")
    if not args.minutes > 0 or args.steps < 1 or args.episodes < 1 or args.workers < 1:
        raise ConfigError("--minutes must be positive, --steps, --episodes and --workers at least 1")
    out = Path(args.out)
    dataset = out / "data" / f"{TASK}_{args.demos}demos.hdf5"
    run_dir = out / "run"
    overrides = quickstart_overrides(args.minutes, args.episodes, args.workers, args.steps)
    overrides["train.device"] = args.device
    overrides["train.seed"] = str(args.seed)
    config = build_run_config(POLICY, dataset, n_demos=args.demos, preset=PRESET, overrides=overrides)
    check_new_run_dir(run_dir, config)  # refuse before spending minutes on demos
    start = time.perf_counter()
    timings: list[tuple[str, float]] = []

    print(
        f"[quickstart 1/2] generating {args.demos} scripted-expert demos of {TASK!r} ({IMAGE_SIZE}x{IMAGE_SIZE} "
        f"eye-in-hand images, the policy sees the centre {CROP}x{CROP}) in {args.workers} worker(s) -> {dataset}",
        flush=True,
    )
    t = time.perf_counter()
    summary = generate(TASK, args.demos, dataset, workers=args.workers, image_size=IMAGE_SIZE)
    timings.append(("demos", time.perf_counter() - t))
    print(f"[quickstart 1/2] {summary.demos} demos ready in {timings[-1][1]:.0f} s", flush=True)

    print(
        f"[quickstart 2/2] training {POLICY} (preset {PRESET}) for {args.steps} steps (at most {args.minutes:g} min) "
        f"on {args.device}, then "
        f"evaluating {args.episodes} episodes -> {run_dir}",
        flush=True,
    )
    t = time.perf_counter()
    result = train(config, run_dir)
    timings.append(("train + evaluation", time.perf_counter() - t))

    total = time.perf_counter() - start
    print(
        "[quickstart] done in "
        + ", ".join(f"{name} {seconds:.0f} s" for name, seconds in timings)
        + f"; total {total / 60:.1f} min"
    )
    if result.best_success is not None:
        print(f"[quickstart] success rate {100 * result.best_success:.0f}% after {result.step} steps")
    print(f"[quickstart] report: {run_dir / 'report.md'}; checkpoint: {result.checkpoint}")
    print(f"[quickstart] evaluate more episodes: isp eval --checkpoint {result.checkpoint} --episodes 50 --workers 2")
    return 0
