"""``isp convert-delta IN OUT``: a delta-action robomimic/MimicGen file -> absolute actions by state replay."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("src", help="robomimic HDF5 file with delta OSC actions and simulator states")
    parser.add_argument("dst", help="new HDF5 file to write (absolute 7-D actions, actions_10d, absolute env_args)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from isp.sim.convert import convert_to_absolute

    print(convert_to_absolute(args.src, args.dst, progress=not args.no_progress))
    return 0
