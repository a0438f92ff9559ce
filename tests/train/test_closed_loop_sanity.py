"""Sanity of the learning path: a policy fit to a handful of scripted lift demos, then run from their seeds.

Everything between the data and the controller is on this path: demo generation, decoding,
windows, normaliser, the policy's action frame and prediction type, EMA, the sampler, the agent's
observation history, the chunk executor and the simulator. The test asserts the open-loop fit on
the demos' own windows and that the policy replays at least 4 of the 5 demos in closed loop, each
episode started from the seed its demo was generated from (read from the file: a seed whose
scripted episode failed is skipped by ``generate``, so demo ``k`` need not be seed ``k``).

History, kept because it explains the settings: replay failed (0 of 5: the policy grasped and held
the cube at the lift threshold) until the demos went on past the first success
(``isp generate --steps-after-success``, default 15), since demos that ended at the threshold padded
every late window with the threshold pose; and the epsilon target fitted to 52 mm where the
clean-chunk target fits to 10 mm. ISP-SO(2) ``small`` needs 2,000 steps: on a 2-core AMD EPYC it
replayed 5 of 5 within 120 steps; on a 2-core Intel Xeon 3 of 5 within 120 and 4 of 5 within 400,
lift's horizon, so the episodes run to it (a replay that misses a grasp may retry; sampling is
seeded per episode, so the longer horizon can only add successes). The quick start's ``cpu`` preset
trains twice as fast but replayed 4 of 5 at 1,500 steps at 2 threads and 3 of 5 under the suite's
``-n 2``, so it is not used. The replay counts of each setting tried are in docs/results.md ("The
closed-loop sanity fit").
"""

from __future__ import annotations

import json

import pytest

from isp.policies.base import load_policy
from isp.sim.evaluate import evaluate
from isp.sim.generate import demo_seeds, generate
from isp.sim.tasks import task_spec
from isp.train.checkpoint_eval import LoadedAgentFactory, checkpoint_camera
from isp.train.config import build_run_config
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
    policy_name, preset, steps = CASES[case]
    config = build_run_config(
        policy_name,
        lift_demos,
        n_demos=N_DEMOS,
        preset=preset,
        overrides={**OVERRIDES, "train.max_steps": str(steps), "train.epochs": "100000"},
    )
    result = train(config, tmp_path / "run", echo=lambda message: None)
    records = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    error = [r for r in records if r["kind"] == "action_error"][-1]
    seeds = demo_seeds(lift_demos, N_DEMOS)
    assert len(seeds) == N_DEMOS
    policy = load_policy(result.checkpoint, map_location="cpu")
    factory = LoadedAgentFactory(policy, "cpu", checkpoint_camera(result.checkpoint))
    replay = evaluate(
        factory,
        "lift",
        seeds,
        env_kwargs={"image_size": IMAGE_SIZE, "horizon": task_spec("lift").horizon},
        progress=False,
    )
    assert [e.seed for e in replay.episodes] == seeds
    report = (
        f"{case}: {steps} steps, open loop on its demos {error['train_windows/pos_err_mm']:.1f} mm, "
        f"{error['train_windows/rot_err_deg']:.1f} deg, gripper {error['train_windows/gripper_acc']:.2f}; "
        f"closed loop from the demos' seeds {seeds}: "
        + ", ".join(f"{'success' if e.success else 'failure'} in {e.steps} steps" for e in replay.episodes)
    )
    print("\n" + report)
    assert error["train_windows/pos_err_mm"] < 25.0, report
    assert error["train_windows/rot_err_deg"] < 5.0, report
    assert error["train_windows/gripper_acc"] > 0.9, report
    assert sum(e.success for e in replay.episodes) >= N_DEMOS - 1, report
