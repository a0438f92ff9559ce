"""Sanity of the learning path: a policy fit to a handful of scripted lift demos, then run from their seeds.

Everything between the data and the controller is on this path: demo generation, decoding,
windows, normaliser, the policy's action frame and prediction type, EMA, the sampler, the agent's
observation history, the chunk executor and the simulator. The test asserts the open-loop fit on
the demos' own windows (measured with the epsilon target before the fix: 52 mm and 73% gripper
sign after 1,500 steps; with the clean-chunk target 10 mm and 98%) and that the policy replays at
least 4 of the 5 demos in closed loop from their seeds. Replay failed (0 of 5: the policy grasped
and then held the cube at the lift threshold) until the demos went on past the first success
(``isp generate --steps-after-success``, default 15): demos that ended at the threshold padded
every late window with the threshold pose. ISP-SO(2) ``small`` needs more steps than Diffusion
Policy: on a 2-core AMD EPYC 1,500 steps replayed 4 of 5 (11.7 mm open loop), 2,000 steps all 5
(11.0 mm, 0.6 degrees, gripper 99%) within 120 steps. On a 2-core Intel Xeon the same 2,000 steps
train to another policy (other kernels, other rounding: 9.7 mm, 0.6 degrees, 99%), which replays 3
of 5 within 120 steps and 4 of 5 within 400, lift's horizon (MimicGen's). The episodes run to
that horizon: a replay that misses a grasp may retry, as in any evaluation, and since sampling is
seeded per episode the first 120 steps are the same, so the longer horizon can only add successes.
The ISP-SO(2) fit is the suite's longest test (866 s; the suite took 1,173 s under ``-n 2`` on the
AMD EPYC; on a faster day of the same machine 504 s and 742 s). On that machine training seeds 1
and 2 (``train.seed``) replay 4 and 5 of 5 at these
2,000 steps; a batch of 16, which would save about 40% of the fit, replays 4, 3 and 5 of 5 at seeds
0-2, so the test keeps the batch of 32.
"""

from __future__ import annotations

import json

import pytest

from isp.sim.generate import generate
from isp.sim.tasks import task_spec
from isp.train.config import build_run_config
from isp.train.evaluation import evaluate_checkpoint
from isp.train.trainer import train

N_DEMOS = 5
IMAGE_SIZE = 48
# fit the demos: constant lr after a short warm-up, no augmentation, no held-out demo, no rollouts
OVERRIDES = {
    "train.batch_size": "32",
    "train.lr": "1e-3",
    "train.lr_scheduler": "constant_with_warmup",
    "train.lr_warmup_steps": "30",
    "train.num_workers": "0",
    "train.rollout_every": "0",
    "train.val_every": "0",
    "train.action_error_every": "100000",  # measured once, at the end
    "train.checkpoint_every": "1000",
    "train.log_every": "50",
    "train.progress": "false",
    "train.device": "cpu",
    "data.val_fraction": "0",
    "data.rotation_augmentation": "false",
}
CASES = {
    # policy, preset, optimiser steps
    "diffusion_policy": ("diffusion_policy", "small", 1000),
    "isp_so2": ("isp_so2", "small", 2000),
}


@pytest.fixture(scope="module")
def lift_demos(tmp_path_factory):
    path = tmp_path_factory.mktemp("sanity") / "lift.hdf5"
    generate("lift", N_DEMOS, path, workers=1, image_size=IMAGE_SIZE, progress=False)
    return path


@pytest.mark.slow
@pytest.mark.heavy
@pytest.mark.parametrize("case", sorted(CASES))
def test_policy_fit_to_five_demos_replays_them(case, lift_demos, tmp_path):
    policy, preset, steps = CASES[case]
    config = build_run_config(policy, lift_demos, n_demos=N_DEMOS, preset=preset,
                              overrides={**OVERRIDES, "train.max_steps": str(steps), "train.epochs": "100000"})
    result = train(config, tmp_path / "run", echo=lambda message: None)
    records = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    error = [r for r in records if r["kind"] == "action_error"][-1]
    summary = evaluate_checkpoint(result.checkpoint, task="lift", episodes=N_DEMOS, seed=0, workers=1,
                                  env_kwargs={"image_size": IMAGE_SIZE, "horizon": task_spec("lift").horizon}, progress=False,
                                  echo=lambda message: None)
    report = (f"{case}: {steps} steps, open loop on its demos {error['train_windows/pos_err_mm']:.1f} mm, "
              f"{error['train_windows/rot_err_deg']:.1f} deg, gripper {error['train_windows/gripper_acc']:.2f}; "
              f"closed loop {summary['eval/success_rate']:.0%} on the demos' seeds")
    print("\n" + report)
    assert error["train_windows/pos_err_mm"] < 25.0, report
    assert error["train_windows/rot_err_deg"] < 5.0, report
    assert error["train_windows/gripper_acc"] > 0.9, report
    assert summary["episodes"] == N_DEMOS
    assert summary["eval/success_rate"] >= 0.8, report
