"""How far a stack policy gets: which stage of the stack each episode reaches.

    python benchmarks/stack_anatomy.py CHECKPOINT [--episodes 20] [--seed 300100] [--horizon 400]
    python benchmarks/stack_anatomy.py --expert [--episodes 20]        # the scripted expert, for scale

Runs seeded ``stack_d1`` episodes (one process, one thread, the simulator set up as the
checkpoint's training evaluation: ``metadata["eval_env"]``; seeds from 300100, away from the
evaluation seeds 100000+) and records per episode the furthest of these stages it reaches:

    1 grasped   the gripper holds cube A (robosuite's grasp check)
    2 lifted    A at least 4 cm above the table (the success test's margin)
    3 over B    A lifted and within 2 cm of B's centre horizontally
    4 touching  A touching B while lifted
    5 success   A on B, touching, not grasped

and the closest horizontal distance between A and B while A was lifted. A policy that fails at
stage 1 does not find or grasp A; one that fails between 2 and 3 carries A but does not find B;
one past 3 that fails places or lets go wrongly. Prints one JSON line per episode, then counts.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from isp.policies.agent import PolicyAgent
from isp.policies.base import load_policy, read_checkpoint
from isp.sim.env import make_env
from isp.sim.agents import ExpertAgent
from isp.train.evaluation import checkpoint_camera

STAGES = ("none", "grasped", "lifted", "over B", "touching", "success")
OVER_B_M = 0.02


def stage(stack) -> tuple[int, float | None]:
    """(the stage the simulator is in now, A's horizontal distance to B if A is lifted)."""
    a = np.array(stack.sim.data.body_xpos[stack.cubeA_body_id])
    b = np.array(stack.sim.data.body_xpos[stack.cubeB_body_id])
    if stack._check_success():
        return 5, float(np.linalg.norm(a[:2] - b[:2]))
    if not stack._check_cubeA_lifted():
        return int(stack._check_grasp(gripper=stack.robots[0].gripper, object_geoms=stack.cubeA)), None
    distance = float(np.linalg.norm(a[:2] - b[:2]))
    if stack.check_contact(stack.cubeA, stack.cubeB):
        return 4, distance
    return (3 if distance < OVER_B_M else 2), distance


def episode(env, agent, seed: int, horizon: int) -> dict:
    """One episode of ``agent`` (the runner's protocol: optionally ``bind(env, seed)``, ``reset()``,
    ``act(frame) -> (k, 10)``, optionally ``observe(frame)`` for the frames inside a chunk); its
    furthest stage and closest approach."""
    stack = env.robosuite_env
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
            now, distance = stage(stack)
            best = max(best, now)
            if distance is not None:
                closest = distance if closest is None else min(closest, distance)
            success = info["success"]
            if success or steps >= horizon:
                break
            if observe is not None and index < len(chunk) - 1:
                observe(frame)
    return {"seed": seed, "success": bool(success), "steps": steps, "stage": STAGES[best],
            "closest_mm": None if closest is None else round(1000 * closest, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint", nargs="?")
    parser.add_argument("--expert", action="store_true", help="run the scripted expert instead of a checkpoint")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=300_100, help="first episode seed (default 300100)")
    parser.add_argument("--horizon", type=int, default=400)
    args = parser.parse_args()
    if args.expert == (args.checkpoint is not None):
        parser.error("give a CHECKPOINT or --expert")
    torch.set_num_threads(1)
    env_kwargs = {} if args.expert else read_checkpoint(args.checkpoint).get("metadata", {}).get("eval_env", {})
    env = make_env("stack_d1", **{**env_kwargs, "horizon": args.horizon})
    if args.expert:
        agent = ExpertAgent()
    else:
        agent = PolicyAgent(load_policy(args.checkpoint), camera=checkpoint_camera(args.checkpoint))
    rows = []
    try:
        for seed in range(args.seed, args.seed + args.episodes):
            rows.append(episode(env, agent, seed, args.horizon))
            print(json.dumps(rows[-1]), flush=True)
    finally:
        env.close()
    reached = [STAGES.index(r["stage"]) for r in rows]
    print(f"success {100 * np.mean([r['success'] for r in rows]):.0f}% over {len(rows)} episodes; reached at least: "
          + ", ".join(f"{name} {sum(s >= k for s in reached)}" for k, name in enumerate(STAGES) if k))


if __name__ == "__main__":
    main()
