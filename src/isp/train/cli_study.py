"""``isp study``: a grid of method x task x demos x seed under one budget (see :mod:`isp.train.study`).

    isp study --out runs/study --methods diffusion_policy isp_so2 isp_so3 --tasks lift stack_d1 \\
        --demos 20 50 --seeds 0 1 2 --steps 2000 [--preset small] [train.lr=1e-3 ...]
    isp study --out runs/paper --spec configs/paper_protocol.json     # a grid from a file
    isp study --out runs/study ... --frame-rotations z:45 z:30 x:90,y:90   # + rotated-frame columns
    isp study --out runs/part2 ... --only 'stack_d1-100d-*'   # a part of the grid (shell patterns)
    isp study --out /nfs/runs/paper --spec configs/paper_protocol.json --device cuda --ray auto
                                                              # every cell a Ray task on a cluster

Re-run the same command to continue a stopped study: finished cells are skipped (and only their
missing frame-rotation evaluations are run). With ``--ray`` the cells run as Ray tasks
(:mod:`isp.train.study_ray`, docs/cluster.md); without it, one after another in this process.
"""

from __future__ import annotations

import argparse
import os

#: the frame rotations the help suggests: in C8 (isp_so2's group) but not I60, in neither, in I60
#: (isp_so3's group) but not C8
SUGGESTED_FRAME_ROTATIONS = ("z:45", "z:30", "x:90,y:90")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="study directory (created; a re-run continues it)")
    parser.add_argument(
        "--spec", default=None, help="a study.json-style file with the grid (the grid options are then not given)"
    )
    parser.add_argument(
        "--methods",
        nargs="+",
        metavar="POLICY[:PRESET]",
        help="policies, each with an optional preset (default: --preset; 'paper' = the paper's sizes)",
    )
    parser.add_argument("--tasks", nargs="+", help="simulator tasks (demos are generated)")
    parser.add_argument("--demos", nargs="+", type=int, help="demo counts")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="training seeds (default 0 1 2)")
    parser.add_argument("--preset", default="small", help="preset of the methods that name none (default small)")
    budget = parser.add_mutually_exclusive_group()
    budget.add_argument("--steps", type=int, help="optimiser steps per cell")
    budget.add_argument(
        "--minutes",
        type=float,
        help="training wall minutes per cell (default, with --steps absent too: the paper's 60000 / demos epochs)",
    )
    parser.add_argument("--image-size", type=int, default=48, help="demo image side in pixels (default 48)")
    parser.add_argument(
        "--eval-every", type=int, default=None, help="epochs between evaluations (default 1000 / demos)"
    )
    parser.add_argument("--episodes", type=int, default=50, help="evaluation episodes (default 50, fixed seeds)")
    parser.add_argument(
        "--eval-horizon", type=int, default=None, help="steps per evaluation episode (default: the task's)"
    )
    parser.add_argument("--workers", type=int, default=2, help="simulator workers for demos and evaluation (default 2)")
    parser.add_argument("--device", default="cpu", help="torch device (default cpu)")
    parser.add_argument(
        "--frame-rotations",
        nargs="+",
        default=None,
        metavar="SPEC",
        help="also evaluate every finished cell's best checkpoint on the same episodes with the robot's world frame "
        "rotated by each SPEC, as isp eval --frame-rotation takes it ('z:90', 'x:30,z:45', 'quat:x,y,z,w', "
        "'i60:K'); one table column each; put KEY=VALUE overrides before this option. The rotations may "
        "change between sessions of a study (the missing ones are evaluated; with --spec they replace the "
        "file's). A sensible set: " + " ".join(SUGGESTED_FRAME_ROTATIONS) + " = in C8 (isp_so2's group) "
        "but not I60, in neither group, in I60 (isp_so3's group: 120 deg about the (1,1,-1) diagonal, "
        "which tips world z onto -y) but not C8",
    )
    parser.add_argument(
        "--only",
        nargs="+",
        default=(),
        metavar="PATTERN",
        help="run and report only the cells whose name matches a shell pattern "
        "('stack_d1-100d-*', '*-s0'), in grid order; put KEY=VALUE overrides before this option",
    )
    parser.add_argument(
        "--ray",
        nargs="?",
        const="",
        default=None,
        metavar="ADDRESS",
        help="run every cell as a Ray task: on the cluster at ADDRESS as ray.init takes it ('auto': "
        "the cluster of this node, HOST:PORT, ray://HOST:PORT), or with no ADDRESS on a Ray "
        "instance of this machine alone; --out must be on storage every node mounts (NFS); put "
        "KEY=VALUE overrides before this option (docs/cluster.md)",
    )
    parser.add_argument(
        "--cell-cpus",
        type=int,
        default=None,
        metavar="N",
        help="CPUs a cell asks Ray for, and its torch threads (also without --ray: the threads of "
        "every cell; give the same N to both runners for the same weights); default with "
        "--ray: a GPU node's CPUs shared between its GPUs, or on a CPU cluster a whole node",
    )
    parser.add_argument(
        "--cell-gpus",
        type=float,
        default=None,
        metavar="G",
        help="GPUs a cell asks Ray for (default: 1 with --device cuda, 0 with --device cpu; 0.5 "
        "packs two cells on a GPU)",
    )
    parser.add_argument(
        "--cell-retries",
        type=int,
        default=None,
        metavar="N",
        help="times Ray retries a cell whose worker or node died, each resuming from its last checkpoint (default 3)",
    )
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="config overrides for every cell")


def run(args: argparse.Namespace) -> int:
    from isp.atomic import read_json
    from isp.errors import ConfigError
    from isp.policies.config import parse_overrides
    from isp.train.study import StudySpec

    if args.ray is None and (args.cell_gpus is not None or args.cell_retries is not None):
        raise ConfigError("--cell-gpus and --cell-retries are Ray's: give --ray [ADDRESS] too")
    if args.ray is not None and "=" in args.ray:
        raise ConfigError(f"--ray took {args.ray!r} as its ADDRESS: put KEY=VALUE overrides before --ray")
    if args.cell_cpus is not None and args.cell_cpus < 1:
        raise ConfigError(f"--cell-cpus must be at least 1, got {args.cell_cpus}")
    if args.spec is not None:
        if args.methods or args.tasks or args.demos:
            raise ConfigError("--spec gives the grid: leave out --methods, --tasks and --demos")
        if not os.path.isfile(args.spec):
            raise ConfigError(f"--spec {args.spec}: no such file")
        payload = read_json(args.spec, ConfigError)
        payload["overrides"] = {**payload.get("overrides", {}), **parse_overrides(args.overrides)}
        payload.update(workers=args.workers, device=args.device)
        if args.frame_rotations is not None:
            payload["frame_rotations"] = args.frame_rotations
        spec = StudySpec.from_dict(payload)
    else:
        if not (args.methods and args.tasks and args.demos):
            raise ConfigError("isp study needs --methods, --tasks and --demos (or --spec FILE)")
        spec = StudySpec(
            methods=tuple(args.methods),
            tasks=tuple(args.tasks),
            demos=tuple(args.demos),
            seeds=tuple(args.seeds),
            preset=args.preset,
            image_size=args.image_size,
            steps=args.steps,
            minutes=args.minutes,
            eval_every=args.eval_every,
            episodes=args.episodes,
            eval_horizon=args.eval_horizon,
            workers=args.workers,
            device=args.device,
            overrides=parse_overrides(args.overrides),
            frame_rotations=tuple(args.frame_rotations or ()),
        )
    if args.ray is None:
        from isp.train.study import run_study

        run_study(spec, args.out, only=tuple(args.only), threads=args.cell_cpus)
    else:
        from isp.train.study_ray import run_study_ray

        run_study_ray(
            spec,
            args.out,
            address=args.ray or None,
            cell_cpus=args.cell_cpus,
            cell_gpus=args.cell_gpus,
            only=tuple(args.only),
            retries=3 if args.cell_retries is None else args.cell_retries,
        )
    return 0
