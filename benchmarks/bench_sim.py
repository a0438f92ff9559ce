"""Simulation speed: env steps/s with the eye-in-hand camera, and seconds per successful demo.

    .venv/bin/python benchmarks/bench_sim.py [--steps 200] [--demos 3] [--tasks lift stack_d1 ...]
    .venv/bin/python benchmarks/bench_sim.py --success 50 --workers 2 [--tasks ...]   # expert success rates

Steps/s: the lift task holding still (physics + one camera render + observations per step), at
84x84 and 224x224, and without rendering. Seconds per demo: the scripted expert recorded as
``isp generate`` records it (one process), failures included in the time.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def steps_per_second(task: str, image_size: int, steps: int, render: bool = True) -> float:
    from isp.sim.env import make_env

    env = make_env(task, image_size=image_size, render=render)
    try:
        env.reset(seed=0)
        hold = env.current_action()
        for _ in range(10):  # warm-up
            env.step(hold)
        start = time.perf_counter()
        for _ in range(steps):
            env.step(hold)
        return steps / (time.perf_counter() - start)
    finally:
        env.close()


def seconds_per_demo(task: str, demos: int) -> tuple[float, int, int, float]:
    """(seconds per successful demo, successes, attempts, mean steps per demo)."""
    from isp.sim.env import make_env
    from isp.sim.experts import make_expert
    from isp.sim.rollout import record_expert_episode

    env = make_env(task)
    try:
        expert = make_expert(env)
        start, ok, tried, lengths = time.perf_counter(), 0, 0, []
        seed = 0
        while ok < demos and tried < 3 * demos:
            episode = record_expert_episode(env, seed, expert=expert)
            tried, seed = tried + 1, seed + 1
            if episode.success:
                ok += 1
                lengths.append(episode.num_samples)
        return (time.perf_counter() - start) / max(ok, 1), ok, tried, float(np.mean(lengths)) if lengths else 0.0
    finally:
        env.close()


def expert_success(task: str, seeds: int, workers: int) -> None:
    """The scripted expert through the evaluation runner on seeds 0..seeds-1 (no rendering)."""
    from isp.sim.agents import ExpertAgent
    from isp.sim.evaluate import evaluate

    result = evaluate(ExpertAgent, task, seeds, workers=workers, env_kwargs={"render": False}, progress=False)
    failed = [e.seed for e in result.episodes if not e.success]
    print(
        f"  {task:16s} {result.success_rate:5.0%} over {seeds} seeds, {result.seconds:.0f} s with {workers} workers, failed seeds {failed}",
        flush=True,
    )


def main() -> None:
    from isp.sim.experts import EXPERTS

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--demos", type=int, default=3)
    parser.add_argument("--tasks", nargs="*", default=sorted(EXPERTS))
    parser.add_argument("--skip-demos", action="store_true")
    parser.add_argument("--success", type=int, default=0, help="only measure expert success over this many seeds")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    if args.success:
        print("scripted-expert success (evaluation runner, seeds 0..N-1):")
        for task in args.tasks:
            expert_success(task, args.success, args.workers)
        return
    print("env steps/s (lift, holding still, one process):")
    for size in (84, 224):
        print(f"  eye-in-hand {size}x{size}: {steps_per_second('lift', size, args.steps):6.1f} steps/s")
    print(f"  no rendering:       {steps_per_second('lift', 84, args.steps, render=False):6.1f} steps/s")
    if args.skip_demos:
        return
    print(f"seconds per successful demo (84x84, recorded, one process, {args.demos} demos):")
    for task in args.tasks:
        sec, ok, tried, length = seconds_per_demo(task, args.demos)
        print(f"  {task:16s} {sec:6.1f} s/demo  ({ok}/{tried} succeeded, {length:.0f} steps per demo)", flush=True)


if __name__ == "__main__":
    main()
