"""The ``isp`` command. Thin: each sub-command lives in the module of its area, named
``cli_<command>.py`` (``isp generate`` in ``isp/sim/cli_generate.py``), which provides
``add_arguments(parser)`` and ``run(args) -> int``.

An :class:`isp.errors.ISPError` is printed as one line (``isp: error: ...``) with exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from isp.errors import ISPError

# sub-command -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "data": ("isp.data.cli_data", "inspect and validate datasets (robomimic HDF5 files, LeRobot directories)"),
    "export": ("isp.data.cli_export", "convert a robomimic HDF5 file to a LeRobot dataset directory, or back"),
    "generate": ("isp.sim.cli_generate", "generate scripted-expert demonstrations in simulation"),
    "train": ("isp.train.cli_train", "train a policy on a dataset"),
    "eval": ("isp.train.cli_eval", "evaluate a checkpoint in simulation"),
    "quickstart": ("isp.train.cli_quickstart", "generate demos, train a small ISP policy, evaluate, report"),
    "study": ("isp.train.cli_study", "a grid of method x task x demos x seed: train, evaluate, tabulate"),
    "serve": ("isp.serve.cli_serve", "serve a checkpoint to a robot over the network"),
    "convert-delta": (
        "isp.sim.cli_convert_delta",
        "convert a delta-action robomimic/MimicGen file to absolute actions by replaying its states",
    ),
}


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="isp", description="Image-to-Sphere Policy: train, evaluate and deploy.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        sp = sub.add_parser(name, help=help_text, description=help_text)
        # Import only the module of the command being run: the others may pull heavy libraries.
        if argv and argv[0] == name:
            module = importlib.import_module(module_name)
            module.add_arguments(sp)
            sp.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except ISPError as exc:
        print(f"isp {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"isp {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
