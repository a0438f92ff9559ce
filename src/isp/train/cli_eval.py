"""``isp eval``: success rate of a checkpoint in simulation, with JSON results and videos.

    isp eval --checkpoint runs/lift/checkpoints/latest --task lift --episodes 50 --workers 2 --video 2
    isp eval --checkpoint runs/lift            # a run directory: its best readable checkpoint (else latest)
    isp eval --checkpoint runs/lift --frame-rotation z:45   # the robot's world frame turned 45 deg
    isp eval --checkpoint runs/lift --sampler ddim:8        # another sampler or step count

Episode seeds are ``--seed, --seed + 1, ...`` (default 100000, the training rollouts' seeds).
The task defaults to the one the checkpoint was trained for, with the dataset's camera set-up.
Results go to ``RUN/evals/<checkpoint>-<task>-seed<S>-n<N>/results.json`` (+ ``videos/``), or
``--out DIR``; a directory that already holds results is not overwritten.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path

from isp.errors import CheckpointError, ConfigError
from isp.policies.base import read_checkpoint

RESULTS_FILE = "results.json"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--checkpoint", required=True, help="checkpoint directory, or a run directory (its best checkpoint)"
    )
    parser.add_argument("--task", default=None, help="simulator task (default: the task the checkpoint was trained on)")
    parser.add_argument("--episodes", type=int, default=50, help="number of episodes (default 50)")
    parser.add_argument("--workers", type=int, default=1, help="simulator worker processes (default 1)")
    parser.add_argument(
        "--video", type=int, default=1, metavar="N", help="record the first N episodes as mp4 (default 1)"
    )
    parser.add_argument("--seed", type=int, default=100_000, help="seed of the first episode (default 100000)")
    parser.add_argument("--device", default="cpu", help="torch device of the policy (default cpu)")
    parser.add_argument("--policy", default=None, help="refuse a checkpoint of another policy type")
    parser.add_argument(
        "--frame-rotation",
        default=None,
        metavar="SPEC",
        help="run with the robot's world frame rotated by SPEC: 'z:90', 'x:30,z:45' (in that order), "
        "'quat:x,y,z,w' or 'i60:K' (element K of I60); the simulator is untouched",
    )
    parser.add_argument(
        "--sampler",
        default=None,
        metavar="NAME[:STEPS]",
        help="sample with NAME and STEPS instead of the checkpoint's own sampler: 'ddim:16' or 'ddpm:100' "
        "(diffusion), 'euler:2' or 'midpoint:4' (flow matching)",
    )
    parser.add_argument("--out", default=None, help="results directory")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def resolve_checkpoint(path: Path, say: Callable[[str], None] = print) -> Path:
    """A checkpoint directory as given, or the best (else latest) checkpoint of a run directory;
    a best checkpoint that cannot be read is passed over with a line to ``say`` naming it and why."""
    if (path / "config.json").is_file() and not (path / "checkpoints").is_dir():
        return path
    root = path / "checkpoints"
    if not root.is_dir():
        raise CheckpointError(
            f"{path}: neither a checkpoint (config.json + model.safetensors) nor a run directory (checkpoints/)"
        )
    best, unreadable = [], []
    for child in sorted(root.iterdir()):
        if child.is_dir() and child.name.startswith("best-"):
            try:
                meta = read_checkpoint(child).get("metadata", {})
                success = float(child.name.rsplit("success", 1)[1])
            except CheckpointError as exc:
                unreadable.append((child, str(exc)))
                continue
            except (ValueError, IndexError):
                unreadable.append((child, "its name is not best-epochN-successX"))
                continue
            best.append((success, -int(meta.get("epoch", 0)), child))
    if not best and not (root / "latest").is_dir():
        why = "".join(f"; {child.name} is unreadable ({reason})" for child, reason in unreadable)
        raise CheckpointError(f"{path}: the run has no checkpoint yet{why}")
    chosen = max(best, key=lambda b: (b[0], b[1]))[2] if best else root / "latest"
    for child, reason in unreadable:
        say(
            f"[eval] warning: skipped the unreadable best checkpoint {child} ({reason}); evaluating {chosen.name} instead"
        )
    return chosen


def resolve_task(metadata: dict, task: str | None) -> str:
    from isp.sim.tasks import task_for_env_name, task_spec

    if task is not None:
        return task_spec(task).name
    if metadata.get("task"):
        return task_spec(metadata["task"]).name
    if metadata.get("env_name"):
        return task_for_env_name(metadata["env_name"]).name
    raise ConfigError("the checkpoint does not say which task it was trained on; give --task")


def run(args: argparse.Namespace) -> int:
    from isp.policies.frame_rotation import parse_frame_rotation, rotation_file_name
    from isp.train.checkpoint_eval import evaluate_checkpoint, parse_sampler, write_results

    for name in ("episodes", "workers"):
        if getattr(args, name) < 1:
            raise ConfigError(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.video < 0:
        raise ConfigError(f"--video must be >= 0, got {args.video}")
    rotation = None if args.frame_rotation is None else parse_frame_rotation(args.frame_rotation)
    if args.sampler is not None:
        parse_sampler(args.sampler)  # a malformed spec fails before the checkpoint is read
    checkpoint = resolve_checkpoint(Path(args.checkpoint))
    payload = read_checkpoint(checkpoint)
    metadata = payload.get("metadata", {})
    task = resolve_task(metadata, args.task)
    env_kwargs = dict(metadata.get("eval_env") or {}) if task == metadata.get("task") else {}
    suffix = "" if args.frame_rotation is None else "-frame-" + rotation_file_name(args.frame_rotation)
    if args.sampler is not None:
        suffix += "-sampler-" + args.sampler.replace(":", "")
    if args.out is not None:
        out = Path(args.out)
    elif checkpoint.parent.name == "checkpoints":
        out = checkpoint.parent.parent / "evals" / f"{checkpoint.name}-{task}-seed{args.seed}-n{args.episodes}{suffix}"
    else:
        out = checkpoint.parent / f"{checkpoint.name}-eval-{task}-seed{args.seed}-n{args.episodes}{suffix}"
    if (out / RESULTS_FILE).exists():
        raise ConfigError(f"{out} already holds evaluation results; choose another --out")
    print(
        f"[eval] checkpoint {checkpoint} ({payload['policy']}, epoch {metadata.get('epoch', '?')}, step {metadata.get('step', '?')})"
    )
    summary = evaluate_checkpoint(
        checkpoint,
        task=task,
        episodes=args.episodes,
        seed=args.seed,
        workers=args.workers,
        videos=args.video,
        video_dir=out / "videos" if args.video else None,
        device=args.device,
        env_kwargs=env_kwargs,
        expected_policy=args.policy,
        video_root=out,
        progress=not args.no_progress,
        frame_rotation=rotation,
        sampler=args.sampler,
    )
    write_results(out / RESULTS_FILE, summary, checkpoint)
    print(json.dumps({k: summary[k] for k in ("task", "episodes", "eval/success_rate", "eval/mean_length", "videos")}))
    if rotation is not None:
        relation = (
            "in the policy's symmetry group: an exactly equivariant policy scores as unrotated, up to sampling noise"
            if summary["frame_rotation_in_symmetry_group"]
            else "outside the policy's symmetry group: nothing ties this score to the unrotated one"
        )
        print(f"[eval] frame rotation {args.frame_rotation}: {relation}")
    print(f"[eval] results in {out / RESULTS_FILE}")
    return 0
