"""``isp generate``: scripted-expert demonstrations as a robomimic HDF5 file (parallel, resumable)."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from isp.sim.generate import STEPS_AFTER_SUCCESS
    from isp.sim.tasks import TASKS

    parser.add_argument("--task", required=True, choices=sorted(TASKS), help="task to demonstrate")
    parser.add_argument("--demos", type=int, required=True, help="number of successful demos the file should hold")
    parser.add_argument("--out", required=True, help="output .hdf5 file (re-run the same command to resume it)")
    parser.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    parser.add_argument(
        "--seed", type=int, default=0, help="first episode seed; seeds seed, seed+1, ... are tried in order"
    )
    parser.add_argument(
        "--image-size",
        type=int,
        default=84,
        help="eye-in-hand image height = width in pixels (default 84; 224 for the paper's large images, 48 or 96 for CPU runs)",
    )
    parser.add_argument(
        "--steps-after-success",
        type=int,
        default=STEPS_AFTER_SUCCESS,
        help=f"steps the expert goes on recording after the task first succeeds (default {STEPS_AFTER_SUCCESS})",
    )
    parser.add_argument(
        "--push-probability",
        type=float,
        default=0.0,
        help="chance per step with the gripper open that the executed command is pushed off the recorded expert command "
        "(DART-style recovery data, see isp.sim.pushes; default 0: clean demos)",
    )
    parser.add_argument(
        "--push-cm",
        type=float,
        nargs=2,
        default=(1.0, 3.0),
        metavar=("MIN", "MAX"),
        help="range of a push's horizontal offset in cm (default 1 3)",
    )
    parser.add_argument(
        "--push-steps",
        type=int,
        nargs=2,
        default=(3, 8),
        metavar=("MIN", "MAX"),
        help="range of a push's duration in control steps (default 3 8)",
    )
    parser.add_argument(
        "--start-offset-cm",
        type=float,
        default=0.0,
        metavar="R",
        help="move the hand, before recording, to a random start within R cm of its reset pose "
        "(horizontally; R/2 vertically; see isp.sim.pushes; default 0)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from isp.sim.generate import generate
    from isp.sim.pushes import PushConfig

    pushes = PushConfig(
        probability=args.push_probability,
        min_offset_m=args.push_cm[0] / 100,
        max_offset_m=args.push_cm[1] / 100,
        min_steps=args.push_steps[0],
        max_steps=args.push_steps[1],
        start_offset_m=args.start_offset_cm / 100,
    )
    summary = generate(
        args.task,
        args.demos,
        args.out,
        workers=args.workers,
        seed=args.seed,
        image_size=args.image_size,
        progress=not args.no_progress,
        steps_after_success=args.steps_after_success,
        pushes=pushes,
    )
    print(summary)
    return 0
