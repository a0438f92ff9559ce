"""Closed-loop success of few-step sampling: flow matching at 1, 2, 4, 8 Euler steps against DDIM at 8
and 16 steps, the quick start's recipe (ISP-SO(2), preset ``cpu``, 50 ``lift`` demos, 1,250 steps) at
several training seeds, every policy on the same held-out episodes.

Per training seed it trains two policies that differ only in ``policy.objective`` (``diffusion``,
sampled with DDIM; ``flow_matching``, sampled with Euler steps), then evaluates each EMA policy
once per sampler setting. Resumable: a finished run or evaluation in ``--out`` is not redone.

    python benchmarks/few_step_success.py --out /tmp/few_step --seeds 0 1 2

Writes ``OUT/results.jsonl`` (one line per policy and setting) and prints the table.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

OBJECTIVES = {"diffusion": ("ddim:8", "ddim:16"), "flow_matching": ("euler:1", "euler:2", "euler:4", "euler:8")}


def train_one(dataset: Path, run_dir: Path, objective: str, seed: int, steps: int, demos: int) -> Path:
    """Train (or finish training) one quick-start policy; its final EMA checkpoint."""
    from isp.train.cli_quickstart import POLICY, PRESET, quickstart_overrides
    from isp.train.config import build_run_config
    from isp.train.trainer import train

    latest = run_dir / "checkpoints" / "latest"
    state = latest / "training_state.json"
    if state.exists() and json.loads(state.read_text())["state"].get("finished"):
        return latest
    overrides = quickstart_overrides(minutes=1e6, episodes=1, workers=1, steps=steps)
    overrides.update(
        {
            "train.rollout_every": "0",
            "train.seed": str(seed),
            "train.device": "cpu",
            "train.progress": "false",
            "policy.objective": objective,
        }
    )
    config = build_run_config(POLICY, dataset, n_demos=demos, preset=PRESET, overrides=overrides)
    train(config, run_dir, resume=latest.is_dir())
    return latest


def evaluate_setting(checkpoint: Path, dataset: Path, task: str, setting: str, episodes: int, seed: int) -> dict:
    """Success of ``checkpoint``'s policy sampled with ``setting`` ('ddim:16', 'euler:2', ...) on
    ``task`` at the camera and horizon of ``dataset``, as the trainer's own evaluation runs it
    (``isp eval --sampler SETTING`` does the same from the command line)."""
    from isp.train.checkpoint_eval import eval_env_kwargs, evaluate_checkpoint

    return evaluate_checkpoint(
        checkpoint,
        task=task,
        episodes=episodes,
        seed=seed,
        workers=1,
        sampler=setting,
        env_kwargs=eval_env_kwargs(dataset, task),
        progress=False,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=1250)
    parser.add_argument("--demos", type=int, default=50)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--eval-seed", type=int, default=100_000)
    args = parser.parse_args()

    from isp.sim.generate import generate
    from isp.train.cli_quickstart import IMAGE_SIZE, TASK

    args.out.mkdir(parents=True, exist_ok=True)
    dataset = args.out / "data" / f"{TASK}_{args.demos}demos.hdf5"
    generate(TASK, args.demos, dataset, workers=1, image_size=IMAGE_SIZE, progress=False)
    results_path = args.out / "results.jsonl"
    done = {}
    if results_path.exists():
        for line in results_path.read_text().splitlines():
            row = json.loads(line)
            done[(row["objective"], row["seed"], row["setting"])] = row
    for seed in args.seeds:
        for objective, settings in OBJECTIVES.items():
            checkpoint = train_one(dataset, args.out / f"{objective}-s{seed}", objective, seed, args.steps, args.demos)
            for setting in settings:
                if (objective, seed, setting) in done:
                    continue
                summary = evaluate_setting(checkpoint, dataset, TASK, setting, args.episodes, args.eval_seed)
                row = {
                    "objective": objective,
                    "seed": seed,
                    "setting": setting,
                    "success": summary["eval/success_rate"],
                    "mean_length": summary["eval/mean_length"],
                    "seconds": summary["eval/seconds"],
                    "episodes": summary["episodes"],
                    "eval_seed": args.eval_seed,
                }
                done[(objective, seed, setting)] = row
                with results_path.open("a") as f:
                    f.write(json.dumps(row) + "\n")
                print(json.dumps(row), flush=True)
    print("\n| objective | sampler | " + " | ".join(f"seed {s}" for s in args.seeds) + " | mean |")
    print("|---|---|" + "---|" * (len(args.seeds) + 1))
    for objective, settings in OBJECTIVES.items():
        for setting in settings:
            values = [done[(objective, s, setting)]["success"] for s in args.seeds if (objective, s, setting) in done]
            cells = " | ".join(f"{100 * v:.0f}%" for v in values)
            mean = f"{100 * statistics.mean(values):.1f}%" if values else "-"
            print(f"| {objective} | {setting} | {cells} | {mean} |")


if __name__ == "__main__":
    main()
