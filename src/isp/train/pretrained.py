"""A pretrained policy directory: a checkpoint's weights and config, and a model card that says
where they came from.

```
pretrained/<task>-<policy>/
  config.json, model.safetensors   the policy (``isp eval --checkpoint`` and ``load_policy`` read it)
  card.json                        the facts below, machine-readable (tests check the weights against it)
  README.md                        the model card
```

Every fact on the card is read, none typed in: the policy and preset from the run's config; the
demos and the seeds the generator made them from, from the dataset; steps, epochs and training wall
time from the run's metrics; the CPU from ``/proc/cpuinfo``; the success and the episode seeds it was
measured on from an ``isp eval`` results file, or from the run's own evaluation of that checkpoint
(whose episode seeds are the run's ``train.eval_seed`` and on, none of them a demo's).

    python -m isp.train.pretrained RUN_DIR --out pretrained/lift-isp_so2 (--eval RESULTS_JSON | --checkpoint C)
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import shutil
import tempfile
from pathlib import Path
from typing import Any

from isp.atomic import read_json
from isp.errors import CheckpointError, ConfigError
from isp.sim.generate import demo_seeds

CARD = "card.json"
POLICY_FILES = ("config.json", "model.safetensors")


def sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def cpu_name() -> str:
    """The CPU's model name and the core count this process may use (``/proc/cpuinfo``; the platform's
    processor string elsewhere)."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        name = next(line.split(":", 1)[1].strip() for line in lines if line.startswith("model name"))
    except (OSError, StopIteration):
        name = platform.processor() or "unknown CPU"
    return f"{name}, {len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else os.cpu_count()} cores"


def seed_ranges(seeds: list[int]) -> str:
    """``[0, 1, 2, 5, 6]`` -> ``"0-2, 5-6"``."""
    spans: list[list[int]] = []
    for seed in sorted(seeds):
        if spans and seed == spans[-1][1] + 1:
            spans[-1][1] = seed
        else:
            spans.append([seed, seed])
    return ", ".join(f"{a}-{b}" if a != b else f"{a}" for a, b in spans)


def card_facts(run_dir: Path, checkpoint: Path, evaluation: dict[str, Any]) -> dict[str, Any]:
    from isp.policies.base import read_checkpoint
    from isp.train.metrics import read_metrics

    config = read_json(run_dir / "config.json", ConfigError)
    metadata = read_checkpoint(checkpoint).get("metadata", {})
    records = read_metrics(run_dir)
    if Path(evaluation.get("checkpoint", "")).resolve() != checkpoint.resolve():
        raise ConfigError(f"the evaluation is of {evaluation.get('checkpoint')}, not of {checkpoint}")
    from isp.train.checkpoint_eval import eval_env_kwargs

    dataset = Path(config["data"]["path"])
    seeds = demo_seeds(dataset, config["data"]["n_demos"])
    task = evaluation["task"]
    env = metadata.get("eval_env") or eval_env_kwargs(dataset, task)
    episodes = [e["seed"] for e in evaluation["per_episode"]]
    trained = [r for r in records if r.get("kind") == "train" and r.get("step", 0) <= metadata["step"]]
    train = config["train"]
    return {
        "policy": config["policy"],
        "preset": config.get("preset"),
        "task": task,
        "parameters": None,  # filled in by export_pretrained from the loaded policy
        "data": {
            "file": dataset.name,
            "demos": len(seeds),
            "generator_seeds": seed_ranges(seeds),
            "camera": metadata.get("camera"),
            "image_size": env.get("image_size"),
        },
        "training": {
            "step": metadata["step"],
            "epoch": metadata["epoch"],
            "batch_size": train["batch_size"],
            "lr": train["lr"],
            "lr_scheduler": train["lr_scheduler"],
            "seed": train["seed"],
            "ema": metadata.get("ema"),
            "wall_min": round(max((r["time"] for r in trained), default=0.0) / 60, 1),
            "device": train["device"],
            "hardware": cpu_name(),
        },
        "success": {
            "rate": evaluation["eval/success_rate"],
            "episodes": len(episodes),
            "episode_seeds": seed_ranges(episodes),
            "horizon": evaluation["horizon"],
        },
        "sha256": None,
    }


def model_card(facts: dict[str, Any], name: str) -> str:
    d, t, s = facts["data"], facts["training"], facts["success"]
    camera = d["camera"] or {}
    view = ", ".join(f"{k} {v}" for k, v in camera.items() if k in ("crop", "resize") and v) or "the whole frame"
    return f"""# {name}

{facts["policy"]} (preset `{facts["preset"]}`, {facts["parameters"]:,} parameters) trained on `{facts["task"]}`.

- **Data**: {d["demos"]} scripted-expert demos (`isp generate`, seeds {d["generator_seeds"]}), {d["image_size"]} px
  eye-in-hand images; the policy sees {view}.
- **Training**: {t["step"]:,} steps ({t["epoch"]} epochs) at batch {t["batch_size"]}, lr {t["lr"]:g} ({t["lr_scheduler"]}),
  training seed {t["seed"]}, EMA weights: {t["wall_min"]} min on {t["device"]} ({t["hardware"]}).
- **Success**: {100 * s["rate"]:.0f}% over {s["episodes"]} episodes (seeds {s["episode_seeds"]}, {s["horizon"]} steps each), none of
  them seen in training.
- `model.safetensors` sha256 `{facts["sha256"]}`.

Evaluate it, and write a video of its first episode (wrist view and scene camera):

```
isp eval --checkpoint pretrained/{name} --episodes {s["episodes"]} --workers 2 --video 1 --out runs/eval-{name}
```
"""


def run_evaluation(run_dir: Path, checkpoint: Path) -> dict[str, Any]:
    """The training run's own evaluation of ``checkpoint`` (its ``eval`` record at the checkpoint's
    step), as an ``isp eval`` results file would hold it."""
    from isp.policies.base import read_checkpoint
    from isp.train.metrics import read_metrics

    step = read_checkpoint(checkpoint).get("metadata", {}).get("step")
    evals = [r for r in read_metrics(run_dir) if r.get("kind") == "eval" and r.get("step") == step]
    if not evals:
        raise ConfigError(
            f"{run_dir}: no evaluation at step {step}, the step of {checkpoint}; give an `isp eval` results file"
        )
    return {**evals[-1], "checkpoint": str(checkpoint)}


def export_pretrained(
    run_dir: str | os.PathLike,
    evaluation_file: str | os.PathLike | None,
    out: str | os.PathLike,
    checkpoint: str | os.PathLike | None = None,
) -> Path:
    """Write ``out`` (see the module docstring) from ``checkpoint`` of ``run_dir`` (default: the one
    ``evaluation_file`` evaluated), with the success measured by ``evaluation_file`` (None: the run's
    own evaluation at the checkpoint's step, see :func:`run_evaluation`); replaces ``out`` only once
    everything is written."""
    from isp.policies.base import load_policy

    run_dir, out = Path(run_dir), Path(out)
    if evaluation_file is None:
        if checkpoint is None:
            raise ConfigError("give the checkpoint or an evaluation results file that names it")
        evaluation = run_evaluation(run_dir, Path(checkpoint))
    else:
        evaluation = read_json(Path(evaluation_file), ConfigError)
    checkpoint = Path(checkpoint if checkpoint is not None else evaluation["checkpoint"])
    missing = [name for name in POLICY_FILES if not (checkpoint / name).is_file()]
    if missing:
        raise CheckpointError(f"{checkpoint}: missing {missing}")
    facts = card_facts(run_dir, checkpoint, evaluation)
    policy = load_policy(checkpoint)
    facts["parameters"] = sum(p.numel() for p in policy.parameters())
    facts["sha256"] = sha256(checkpoint / "model.safetensors")
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}-", dir=out.parent))
    for name in POLICY_FILES:
        shutil.copyfile(checkpoint / name, staging / name)
    (staging / CARD).write_text(json.dumps(facts, indent=1) + "\n")
    (staging / "README.md").write_text(model_card(facts, out.name))
    if out.exists():
        shutil.rmtree(out)
    staging.rename(out)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m isp.train.pretrained", description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", help="the training run the checkpoint belongs to")
    parser.add_argument(
        "--eval",
        default=None,
        help="an `isp eval` results.json of the checkpoint on held-out seeds (default: the run's own "
        "evaluation at the checkpoint's step)",
    )
    parser.add_argument("--out", required=True, help="pretrained/<task>-<policy>")
    parser.add_argument("--checkpoint", default=None, help="default: the checkpoint the evaluation names")
    args = parser.parse_args(argv)
    print(export_pretrained(args.run_dir, args.eval, args.out, args.checkpoint))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
