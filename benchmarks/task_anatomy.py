"""How far a policy gets in a multi-stage task: which stage each episode reaches.

    python benchmarks/task_anatomy.py CHECKPOINT [--episodes 20] [--seed 300100] [--horizon 400]
    python benchmarks/task_anatomy.py --expert --task square_d2 [--episodes 20]   # the scripted expert

Runs seeded episodes of the checkpoint's task (one process, one thread, the simulator set up as the
checkpoint's training evaluation: ``metadata["eval_env"]``; seeds from 300100, away from the
evaluation seeds 100000+) and records per episode the furthest stage it reaches and the closest
horizontal approach of the carried object to its target (the stages of ``stack_d1`` and
``square_d2`` are defined in ``isp.sim.stages``). Prints one JSON line per episode, then counts.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from isp.policies.agent import PolicyAgent
from isp.policies.base import load_policy, read_checkpoint
from isp.sim.agents import ExpertAgent
from isp.sim.env import make_env
from isp.sim.stages import TASK_STAGES, StageFunction, task_stages
from isp.train.checkpoint_eval import checkpoint_camera


def episode(env, agent, names: tuple[str, ...], stage: StageFunction, seed: int, horizon: int) -> dict:
    """One episode of ``agent`` (the runner's protocol: optionally ``bind(env, seed)``, ``reset()``,
    ``act(frame) -> (k, 10)``, optionally ``observe(frame)`` for the frames inside a chunk); its
    furthest stage (one of ``names``, read by ``stage``) and closest approach."""
    task = env.robosuite_env
    torch.manual_seed(seed)
    frame = env.reset(seed=seed)
    if hasattr(agent, "bind"):
        agent.bind(env, seed)
    agent.reset()
    observe = getattr(agent, "observe", None)
    steps, best, closest, success = 0, 0, None, False
    while steps < horizon and not success:
        chunk = agent.act(frame)
        for index, action in enumerate(chunk):
            frame, _, _, info = env.step(action)
            steps += 1
            now, distance = stage(task)
            best = max(best, now)
            if distance is not None:
                closest = distance if closest is None else min(closest, distance)
            success = info["success"]
            if success or steps >= horizon:
                break
            if observe is not None and index < len(chunk) - 1:
                observe(frame)
    return {
        "seed": seed,
        "success": bool(success),
        "steps": steps,
        "stage": names[best],
        "closest_mm": None if closest is None else round(1000 * closest, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint", nargs="?")
    parser.add_argument("--expert", action="store_true", help="run the scripted expert instead of a checkpoint")
    parser.add_argument(
        "--task", choices=sorted(TASK_STAGES), help="the task (default: the checkpoint's; needed with --expert)"
    )
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=300_100, help="first episode seed (default 300100)")
    parser.add_argument("--horizon", type=int, default=400)
    args = parser.parse_args()
    if args.expert == (args.checkpoint is not None):
        parser.error("give a CHECKPOINT or --expert")
    metadata = {} if args.expert else read_checkpoint(args.checkpoint).get("metadata", {})
    task = args.task or metadata.get("task")
    names, stage = task_stages(task)  # a task without stages fails here, before the simulator starts
    torch.set_num_threads(1)
    env_kwargs = metadata.get("eval_env", {}) if task == metadata.get("task") else {}
    env = make_env(task, **{**env_kwargs, "horizon": args.horizon})
    if args.expert:
        agent = ExpertAgent()
    else:
        agent = PolicyAgent(load_policy(args.checkpoint), camera=checkpoint_camera(args.checkpoint))
    rows = []
    try:
        for seed in range(args.seed, args.seed + args.episodes):
            rows.append(episode(env, agent, names, stage, seed, args.horizon))
            print(json.dumps(rows[-1]), flush=True)
    finally:
        env.close()
    reached = [names.index(r["stage"]) for r in rows]
    print(
        f"{task}: success {100 * np.mean([r['success'] for r in rows]):.0f}% over {len(rows)} episodes; reached at least: "
        + ", ".join(f"{name} {sum(s >= k for s in reached)}" for k, name in enumerate(names) if k)
    )


if __name__ == "__main__":
    main()
