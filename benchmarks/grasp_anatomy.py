"""Where a lift policy closes its gripper, against where the cube is: does it find the cube?

    python benchmarks/grasp_anatomy.py CHECKPOINT [--episodes 30] [--seed 300100] [--horizon 120]
        [--set n_action_steps=4 ...] [--first-chunk]

Runs seeded ``lift`` episodes of the checkpoint's policy (one process, one thread, the simulator set
up as the checkpoint's training evaluation: ``metadata["eval_env"]``) and records, at the
first step where the policy commands the gripper closed, the position p it commands there (where it
means to grasp) and the cube's position c at the episode's start. A policy that finds the cube aims
at it: regressing p on c over the episodes gives a slope near 1 per axis (the scripted expert: 1),
and the spread of p - c is a few millimetres. A policy that goes to the demos' average place has
slope 0 and p - c spreads like the cube itself. The same for the turn: the commanded gripper yaw
there minus the cube's yaw, modulo the cube's 90 degree symmetry (in [-45, 45]; the expert: within
a degree; a policy that does not turn to the cube: spread uniformly, about 26 degrees). Per episode
it prints success, steps, p - c and the yaw error at the first close (world and gripper frame) and
how often the gripper was closed; then the slopes and spreads per axis and the yaw error's spread
and the success rate of aligned and misaligned grasps.
``--first-chunk`` instead compares, on the same seeds, the policy's first prediction from the start
pose (where the image alone says where the cube is: every demo starts from the same pose) with the
scripted expert's first commands: the slope per axis of the policy's position after
``n_action_steps`` steps, relative to the start, on the expert's (1: it reads the cube's place
from the first frame; 0: it does not).
``--set KEY=VALUE`` changes integer policy config fields for the run (e.g. ``n_action_steps``).
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from isp.geometry.rotations import rot6d_to_matrix
from isp.policies.agent import PolicyAgent
from isp.policies.base import load_policy, read_checkpoint
from isp.sim.env import make_env
from isp.sim.experts import make_expert
from isp.sim.experts.base import gripper_yaw, quat_wxyz_to_matrix, yaw_of
from isp.train.checkpoint_eval import checkpoint_camera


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
                    commanded = rot6d_to_matrix(torch.as_tensor(action[3:9], dtype=torch.float64)).numpy()
                    cube_yaw = yaw_of(quat_wxyz_to_matrix(np.array(lift.sim.data.body_xquat[lift.cube_body_id])))
                    first = (aim, rot.T @ aim, symmetric_yaw_error(gripper_yaw(commanded), cube_yaw))
            closed = action[9] > 0
            frame, _, _, info = env.step(action)
            steps += 1
            success = info["success"]
            if success or steps >= horizon:
                break
            if index < len(chunk) - 1:
                agent.observe(frame)
    return {
        "seed": seed,
        "success": bool(success),
        "steps": steps,
        "cube": cube[:2].round(4).tolist(),
        "closes": closes,
        "offset_world_mm": None if first is None else (1000 * first[0]).round(1).tolist(),
        "offset_gripper_mm": None if first is None else (1000 * first[1]).round(1).tolist(),
        "yaw_error_deg": None if first is None else round(first[2], 1),
    }


def symmetric_yaw_error(gripper: float, cube: float) -> float:
    """Degrees in [-45, 45): the gripper's yaw minus the cube's, modulo the cube's quarter turn."""
    return float((np.degrees(gripper - cube) + 45.0) % 90.0 - 45.0)


def summarise(rows: list[dict]) -> str:
    landed = [r for r in rows if r["offset_world_mm"] is not None]
    lines = [
        f"success {100 * np.mean([r['success'] for r in rows]):.0f}% over {len(rows)} episodes; "
        f"{len(landed)} closed the gripper"
    ]
    if len(landed) < 3:
        return "\n".join(lines)
    cube = 1000 * np.array([r["cube"] for r in landed])
    offset = np.array([r["offset_world_mm"] for r in landed])[:, :2]
    centred = cube - cube.mean(0)
    for axis, name in enumerate("xy"):
        slope = np.polyfit(centred[:, axis], (cube + offset)[:, axis], 1)[0]
        lines.append(
            f"  {name}: cube spread {centred[:, axis].std():.1f} mm; first close minus cube: mean "
            f"{offset[:, axis].mean():+.1f} mm, spread {offset[:, axis].std():.1f} mm; slope of the close "
            f"position on the cube position {slope:.2f} (finds the cube: 1, ignores it: 0)"
        )
    yaw = np.array([r["yaw_error_deg"] for r in landed])
    aligned = np.abs(yaw) < 15.0
    rate = {
        name: (
            f"{100 * np.mean([r['success'] for r, a in zip(landed, aligned) if a == flag]):.0f}%"
            if (aligned == flag).any()
            else "-"
        )
        for name, flag in (("aligned", True), ("misaligned", False))
    }
    lines.append(
        f"  yaw at the first close minus the cube's (mod 90): RMS {np.sqrt(np.mean(yaw**2)):.1f} deg "
        f"(turns to the cube: ~0, ignores its yaw: 26); {aligned.sum()} within 15 deg succeed {rate['aligned']}, "
        f"{(~aligned).sum()} beyond succeed {rate['misaligned']}"
    )
    return "\n".join(lines)


def first_chunk(env, agent: PolicyAgent, seeds: range) -> str:
    """Slopes of the policy's first-chunk positions on the expert's (see the module docstring)."""
    expert = make_expert(env)
    steps = agent.policy.config.n_action_steps
    policy_moves, expert_moves = [], []
    for seed in seeds:
        torch.manual_seed(seed)
        frame = env.reset(seed=seed)
        agent.reset()
        start = env.eef_pose()[0]
        policy_moves.append(agent.act(frame)[steps - 1][:3] - start)
        expert.reset()  # plans from the same reset state; its first move needs no simulator step
        expert_moves.append([expert.act() for _ in range(steps)][-1][:3] - start)
    p, e = np.array(policy_moves), np.array(expert_moves)
    return "\n".join(
        f"  {name}: expert's move after {steps} steps spreads {1000 * e[:, axis].std():.1f} mm; policy minus expert RMS "
        f"{1000 * np.sqrt(np.mean((p[:, axis] - e[:, axis]) ** 2)):.1f} mm; slope {np.polyfit(e[:, axis], p[:, axis], 1)[0]:.2f}"
        for axis, name in enumerate("xyz")
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--seed", type=int, default=300_100, help="first episode seed (default 300100)")
    parser.add_argument("--horizon", type=int, default=120)
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    parser.add_argument(
        "--first-chunk", action="store_true", help="compare the first prediction with the expert's instead"
    )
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
        if args.first_chunk:
            print(first_chunk(env, agent, range(args.seed, args.seed + args.episodes)))
            return
        for seed in range(args.seed, args.seed + args.episodes):
            rows.append(episode(env, agent, seed, args.horizon))
            print(json.dumps(rows[-1]), flush=True)
    finally:
        env.close()
    print(summarise(rows))


if __name__ == "__main__":
    main()
