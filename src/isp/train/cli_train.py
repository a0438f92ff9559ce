"""``isp train``: train a policy on a robomimic HDF5 dataset, or ``--resume`` a run.

    isp train --policy isp_so2 --dataset lift.hdf5 --demos 100 --out runs/lift [key=value ...]
    isp train --resume runs/lift
    torchrun --nproc_per_node 2 -m isp.train --policy isp_so3 --dataset stack.hdf5 --out runs/stack

Overrides: ``policy.KEY=value``, ``data.KEY=value``, ``train.KEY=value`` or a plain ``KEY=value``
naming exactly one field (see :mod:`isp.train.config`). The resolved config is printed and saved
as ``config.json`` in the run directory.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from pathlib import Path

from isp.data.source import is_lerobot
from isp.errors import ConfigError
from isp.policies.base import policy_class, policy_names
from isp.policies.config import parse_overrides, replace_config
from isp.train.config import RunConfig, build_run_config, split_overrides


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--policy", help=f"policy name ({', '.join(policy_names())})")
    parser.add_argument(
        "--dataset", help="robomimic HDF5 file (e.g. written by `isp generate`) or LeRobot dataset directory"
    )
    parser.add_argument("--demos", type=int, default=None, help="use the first N demos (default: all)")
    parser.add_argument(
        "--preset", default=None, help="policy preset, e.g. 'tiny' for a CPU trial (default: the paper's sizes)"
    )
    parser.add_argument("--out", default=None, help="run directory (default: runs/<policy>-<dataset>-<time>)")
    parser.add_argument("--device", default=None, help="auto (default), cpu, cuda or cuda:N (= train.device)")
    parser.add_argument(
        "--resume", metavar="RUN_DIR", default=None, help="continue the run in RUN_DIR from its latest checkpoint"
    )
    parser.add_argument(
        "overrides", nargs="*", metavar="KEY=VALUE", help="config overrides, e.g. train.batch_size=32 policy.horizon=16"
    )


def config_from_args(args: argparse.Namespace) -> tuple[RunConfig, Path, bool]:
    """(config, run directory, resume) from the parsed command line."""
    from isp.train import distributed
    from isp.train.rundir import default_run_dir, read_run_config, resume_config

    overrides = parse_overrides(args.overrides)
    if args.device is not None:
        if "train.device" in overrides or "device" in overrides:
            raise ConfigError("give the device once: --device or train.device=")
        overrides["train.device"] = args.device
    if args.resume is not None:
        run_dir = Path(args.resume)
        saved = read_run_config(run_dir)
        for flag, value, expected in (
            ("--policy", args.policy, saved.policy),
            ("--preset", args.preset, saved.preset),
            ("--demos", args.demos, saved.data.n_demos),
        ):
            if value is not None and value != expected:
                raise ConfigError(f"--resume {run_dir}: the run was started with {flag} {expected}, not {value}")
        if args.dataset is not None and str(Path(args.dataset).expanduser().resolve()) != str(saved.data.path):
            raise ConfigError(f"--resume {run_dir}: the run trains on {saved.data.path}, not {args.dataset}")
        if args.out is not None and Path(args.out).resolve() != run_dir.resolve():
            raise ConfigError("--resume continues the run in its own directory; drop --out")
        if not overrides:
            return saved, run_dir, True
        changed = _apply_overrides(saved, overrides)
        return resume_config(run_dir, changed), run_dir, True
    if args.policy is None or args.dataset is None:
        raise ConfigError("isp train needs --policy and --dataset (or --resume RUN_DIR)")
    dataset = Path(args.dataset)
    if not dataset.is_file() and not is_lerobot(dataset):
        what = "not a LeRobot dataset (no meta/info.json)" if dataset.is_dir() else "no such file"
        raise ConfigError(f"--dataset {dataset}: {what}")
    config = build_run_config(args.policy, dataset, n_demos=args.demos, preset=args.preset, overrides=overrides)
    if args.out is None and distributed.launched_by_torchrun():
        raise ConfigError("with torchrun, give the run directory with --out (every process must name the same one)")
    run_dir = Path(args.out) if args.out is not None else default_run_dir(config)
    return config, run_dir, False


def _apply_overrides(config: RunConfig, overrides: dict[str, str]) -> RunConfig:
    """``config`` with ``overrides`` applied (scopes resolved as for a new run)."""
    routed = split_overrides(overrides, policy_class(config.policy).config_class)
    return dataclasses.replace(
        config,
        policy_config=replace_config(config.policy_config, **routed["policy"]),
        data=replace_config(config.data, **routed["data"]),
        train=replace_config(config.train, **routed["train"]),
    )


def run(args: argparse.Namespace) -> int:
    from isp.train.distributed import launched_by_torchrun
    from isp.train.trainer import train

    config, run_dir, resume = config_from_args(args)
    main_process = not launched_by_torchrun() or os.environ.get("RANK", "0") == "0"
    if main_process:
        print(("[train] resuming " if resume else "[train] config ") + f"({run_dir}/config.json):")
        print(config.to_json())
    result = train(config, run_dir, resume=resume)
    if result.best_success is not None and main_process:
        print(f"[train] best success rate {100 * result.best_success:.1f}%")
    return 0
