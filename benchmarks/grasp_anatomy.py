"""Where a lift policy closes its gripper, against where the cube is: does it find the cube?

    python benchmarks/grasp_anatomy.py CHECKPOINT [--episodes 30] [--seed 300100] [--horizon 120]
        [--set n_action_steps=4 ...]

Runs seeded ``lift`` episodes of the checkpoint's policy (one process, one thread, the simulator set
up as the checkpoint's training evaluation: ``metadata["eval_env"]``) and records, at the
first step where the policy commands the gripper closed, the position p it commands there (where it
means to grasp) and the cube's position c at the episode's start. A policy that finds the cube aims
at it: regressing p on c over the episodes gives a slope near 1 per axis (the scripted expert: 1),
and the spread of p - c is a few millimetres. A policy that goes to the demos' average place has
slope 0 and p - c spreads like the cube itself. Per episode it prints success, steps, p - c at the
first close (world and gripper frame) and how often the gripper was closed; then the slopes and
spreads per axis.
``--set KEY=VALUE`` changes integer policy config fields for the run (e.g. ``n_action_steps``).
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from isp.policies.agent import PolicyAgent
from isp.policies.base import load_policy, read_checkpoint
from isp.sim.env import make_env
from isp.train.evaluation import checkpoint_camera


def episode(env, agent: PolicyAgent, seed: int, horizon: int) -> dict:
    """One episode; the first close's offset from the cube's start position."""
    lift = env.robosuite_env
    torch.manual_seed(seed)
    frame = env.reset(seed=seed)
    agent.reset()
    cube = np.array(lift.sim.data.body_xpos[lift.cube_body_id])
    steps, success, closes, first = 0, False, 0, None
    closed = False
    while steps < horizon and not success:
        chunk = agent.act(frame)
        for index, action in enumerate(chunk):
            if action[9] > 0 and not closed:
                closes += 1
                if first is None:
                    _, rot = env.eef_pose()
                    aim = action[:3] - cube
                    first = (aim, rot.T @ aim)
            closed = action[9] > 0
            frame, _, _, info = env.step(action)
            steps += 1
            success = info["success"]
            if success or steps >= horizon:
                break
            if index < len(chunk) - 1:
                agent.observe(frame)
    return {
        "seed": seed, "success": bool(success), "steps": steps, "cube": cube[:2].round(4).tolist(), "closes": closes,
        "offset_world_mm": None if first is None else (1000 * first[0]).round(1).tolist(),
        "offset_gripper_mm": None if first is None else (1000 * first[1]).round(1).tolist(),
    }


def summarise(rows: list[dict]) -> str:
    landed = [r for r in rows if r["offset_world_mm"] is not None]
    lines = [f"success {100 * np.mean([r['success'] for r in rows]):.0f}% over {len(rows)} episodes; "
             f"{len(landed)} closed the gripper"]
    if len(landed) < 3:
        return "\n".join(lines)
    cube = 1000 * np.array([r["cube"] for r in landed])
    offset = np.array([r["offset_world_mm"] for r in landed])[:, :2]
    centred = cube - cube.mean(0)
    for axis, name in enumerate("xy"):
        slope = np.polyfit(centred[:, axis], (cube + offset)[:, axis], 1)[0]
        lines.append(f"  {name}: cube spread {centred[:, axis].std():.1f} mm; first close minus cube: mean "
                     f"{offset[:, axis].mean():+.1f} mm, spread {offset[:, axis].std():.1f} mm; slope of the close "
                     f"position on the cube position {slope:.2f} (finds the cube: 1, ignores it: 0)")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--seed", type=int, default=300_100, help="first episode seed (default 300100)")
    parser.add_argument("--horizon", type=int, default=120)
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    torch.set_num_threads(1)
    policy = load_policy(args.checkpoint)
    for item in args.set:
        key, value = item.split("=", 1)
        if not isinstance(getattr(policy.config, key, None), int):
            raise SystemExit(f"--set {item}: {key!r} is not an integer field of {type(policy.config).__name__}")
        setattr(policy.config, key, int(value))
    agent = PolicyAgent(policy, camera=checkpoint_camera(args.checkpoint))
    env_kwargs = read_checkpoint(args.checkpoint).get("metadata", {}).get("eval_env", {})
    env = make_env("lift", **{**env_kwargs, "horizon": args.horizon})
    rows = []
    try:
        for seed in range(args.seed, args.seed + args.episodes):
            rows.append(episode(env, agent, seed, args.horizon))
            print(json.dumps(rows[-1]), flush=True)
    finally:
        env.close()
    print(summarise(rows))


if __name__ == "__main__":
    main()
