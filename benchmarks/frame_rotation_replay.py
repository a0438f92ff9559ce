"""A trained checkpoint's closed loop in a rotated world frame with the diffusion noise rotated too.

    python benchmarks/frame_rotation_replay.py CHECKPOINT --rotation x:90,y:90 [--seeds 100000 100001]
        [--dataset DATA.hdf5] [--task lift]

``isp eval --frame-rotation`` draws the same noise z in both frames, so for g in the policy's group H
it reproduces the unrotated evaluation in law only. Here every episode runs twice with fixed noise:
unrotated with z, and in the frame rotated by g with g z (the same law). For g in H an equivariant
policy must then execute the same actions, so the per-step difference shows how exact the trained
network is in closed loop (float32 rounding, amplified by contact dynamics) and where trajectories
part. Each line: both outcomes and lengths, the largest executed-action difference, the first step
that differs by more than 1e-4 and, for ``prediction_type="sample"`` (the network's output is x0),
how often a predicted x0 left [-1, 1] (where diffusers' box clamp would act; a policy with a
symmetry group clips by norm instead, which commutes with g).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from isp.geometry.actions import rotate_action
from isp.policies.agent import PolicyAgent
from isp.policies.base import load_policy
from isp.policies.frame_rotation import FrameRotatedAgent, in_symmetry_group, parse_frame_rotation
from isp.sim.agents import ActionRecorder
from isp.sim.env import make_env
from isp.sim.evaluate import run_episode
from isp.train.checkpoint_eval import checkpoint_camera, eval_env_kwargs


class FixedNoiseAgent(PolicyAgent):
    """Samples every chunk from the next noise of a generator seeded at ``reset``, mapped by ``g``."""

    def __init__(self, policy, camera, g: np.ndarray, seed: int):
        super().__init__(policy, camera=camera)
        self.g, self.noise_seed = torch.from_numpy(g).float(), seed
        self.generator = torch.Generator()

    def reset(self) -> None:
        super().reset()
        self.generator.manual_seed(self.noise_seed)

    def act(self, frame: dict[str, np.ndarray]) -> np.ndarray:
        self.observe(frame)
        config = self.policy.config
        z = torch.randn((config.inference_steps + 1, 1, config.horizon, 10), generator=self.generator)
        with torch.inference_mode():
            action = self.policy.predict_action(self.observation(), noise=rotate_action(z, self.g))
        return action[0].double().numpy()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint")
    parser.add_argument("--rotation", required=True, help="an element of the policy's group, e.g. z:45 or x:90,y:90")
    parser.add_argument("--seeds", type=int, nargs="+", default=[100_000, 100_001])
    parser.add_argument("--task", default="lift")
    parser.add_argument("--dataset", default=None, help="the training dataset (its camera and image size)")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    policy = load_policy(args.checkpoint).eval()
    g = parse_frame_rotation(args.rotation)
    H = policy.symmetry_group().numpy()
    print(
        f"{policy.name}: {args.rotation} is {'in' if in_symmetry_group(g, H) else 'NOT in'} its group ({len(H)} elements)"
    )
    outside = {"calls": 0, "over": 0}
    denoise = policy.denoise_with_cond

    def counting(cond, x, t):  # the network's output is x0 itself for prediction_type "sample"
        out = denoise(cond, x, t)
        outside["calls"] += 1
        outside["over"] += int((out[..., :9].abs() > 1).any())
        return out

    if policy.config.prediction_type == "sample":
        policy.denoise_with_cond = counting
    env = make_env(task=args.task, **eval_env_kwargs(args.dataset, args.task))
    camera = checkpoint_camera(args.checkpoint)
    center = policy.normalizer.center
    for seed in args.seeds:
        runs = []
        for rotated in (False, True):
            agent = FixedNoiseAgent(policy, camera, g if rotated else np.eye(3), seed)
            recorder = ActionRecorder(FrameRotatedAgent(agent, g, center) if rotated else agent)
            outside.update(calls=0, over=0)
            result = run_episode(env, recorder, seed=seed)
            runs.append((result, np.concatenate(recorder.chunks), dict(outside)))
        (r0, a0, c0), (r1, a1, c1) = runs
        n = min(len(a0), len(a1))
        gap = np.abs(a0[:n] - a1[:n]).max(1)
        parted = int(np.argmax(gap > 1e-4)) if (gap > 1e-4).any() else None
        clip = (
            ""
            if not c0["calls"]
            else f"; x0 outside [-1, 1] in {c0['over']}/{c0['calls']} and {c1['over']}/{c1['calls']} denoiser calls"
        )
        print(
            f"seed {seed}: success {r0.success} / {r1.success}, steps {r0.steps} / {r1.steps}, "
            f"max |action difference| {gap.max():.1e}, first step above 1e-4: {parted}{clip}",
            flush=True,
        )
    env.close()


if __name__ == "__main__":
    main()
