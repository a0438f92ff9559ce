"""``isp export``: robomimic HDF5 -> LeRobot v3.0 directory, and back.

isp export --format lerobot demos.hdf5 demos_lerobot/        (then LeRobot's tools open it)
isp export --format robomimic demos_lerobot/ demos.hdf5      (mapping stored by isp export, or --feature ...)
"""

from __future__ import annotations

import argparse

from isp.data.cli_data import _features
from isp.data.config import DataConfig
from isp.errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--format", required=True, choices=("lerobot", "robomimic"), help="format to write")
    parser.add_argument("src", help="robomimic HDF5 file (--format lerobot) or LeRobot directory (--format robomimic)")
    parser.add_argument("dst", help="directory (lerobot) or HDF5 file (robomimic) to write; replaced if it exists")
    parser.add_argument("--fps", type=int, default=None, help="lerobot: frame rate (default: env_args control_freq)")
    parser.add_argument("--task", default=None, help="lerobot: task text of every episode (default: the env name)")
    parser.add_argument(
        "--codec", default="libsvtav1", help="lerobot: video encoder (default libsvtav1 = AV1, LeRobot's default)"
    )
    parser.add_argument(
        "--crf", type=int, default=30, help="lerobot: encoder quality, lower is better (default 30, LeRobot's)"
    )
    parser.add_argument(
        "--feature", action="append", default=[], metavar="OURS=FEATURE", help="robomimic: LeRobot feature mapping"
    )
    parser.add_argument("--rotation", default="", help="robomimic: orientation format of eef_rot")
    parser.add_argument("--action-rotation", default="", help="robomimic: orientation format inside the action")


def run(args: argparse.Namespace) -> int:
    from isp.data.lerobot.writer import export_lerobot, export_robomimic

    if args.format == "lerobot":
        if args.feature or args.rotation or args.action_rotation:
            raise ConfigError(
                "--feature/--rotation/--action-rotation describe a LeRobot source: use them with --format robomimic"
            )
        out = export_lerobot(args.src, args.dst, fps=args.fps, task=args.task, codec=args.codec, crf=args.crf)
    else:
        config = DataConfig(
            lerobot_features=_features(args.feature),
            lerobot_rotation=args.rotation,
            lerobot_action_rotation=args.action_rotation,
        )
        out = export_robomimic(args.src, args.dst, config)
    print(f"isp export: wrote {out}")
    return 0
