"""``isp data info FILE`` and ``isp data check FILE`` (a robomimic HDF5 file or a LeRobot directory).

A LeRobot directory is checked with a feature mapping (``--feature OURS=FEATURE[a:b]``,
``--rotation FORMAT``, ``--action-rotation FORMAT``; see :mod:`isp.data.lerobot.mapping`), or the
one ``isp export`` stored in it; ``info`` needs none.

``check`` prints every problem on its own line to stderr and exits 1 (0 when the file is usable);
a file that cannot be read as robomimic at all exits 2 through the top-level CLI.
"""

from __future__ import annotations

import argparse
import json
import sys

from isp.data.checks import check, inspect
from isp.data.config import DEFAULT_OBS_KEYS
from isp.errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="data_command", metavar="ACTION", required=True)
    info = sub.add_parser("info", help="demos, steps, keys, shapes, action kind and env of a file")
    info.add_argument("file")
    info.add_argument("--json", action="store_true", help="print the description as JSON")
    info.add_argument("--obs-key", action="append", default=[], metavar="OURS=THEIRS", help="observation key mapping")
    chk = sub.add_parser("check", help="validate everything the loader relies on")
    chk.add_argument("file")
    chk.add_argument("--filter-key", default=None, help="check only the demos of this robomimic mask")
    chk.add_argument(
        "--skip-images", action="store_true", help="check the image layout but do not decompress the images (faster)"
    )
    chk.add_argument(
        "--absolute", action="store_true", help="treat 7-D actions of a file without controller config as absolute"
    )
    chk.add_argument(
        "--obs-key",
        action="append",
        default=[],
        metavar="OURS=THEIRS",
        help="observation key mapping, e.g. image=agentview_image",
    )
    chk.add_argument(
        "--feature",
        action="append",
        default=[],
        metavar="OURS=FEATURE",
        help="LeRobot feature mapping, e.g. eef_pos=observation.state[0:3] (image, eef_pos, eef_rot, gripper, action)",
    )
    chk.add_argument(
        "--rotation",
        default="",
        help="LeRobot: orientation format of eef_rot (quat_xyzw, quat_wxyz, rotvec, rot6d, euler_xyz, ...)",
    )
    chk.add_argument("--action-rotation", default="", help="LeRobot: orientation format inside the action")


def _obs_keys(pairs: list[str]) -> dict[str, str]:
    keys = dict(DEFAULT_OBS_KEYS)
    for pair in pairs:
        ours, sep, theirs = pair.partition("=")
        if not sep or ours not in keys or not theirs:
            raise ConfigError(f"--obs-key {pair!r}: expected OURS=THEIRS with OURS one of {sorted(keys)}")
        keys[ours] = theirs
    return keys


def _features(pairs: list[str]) -> dict[str, str]:
    features = {}
    for pair in pairs:
        ours, sep, theirs = pair.partition("=")
        if not sep or not ours or not theirs:
            raise ConfigError(f"--feature {pair!r}: expected OURS=FEATURE or OURS=FEATURE[START:STOP]")
        features[ours] = theirs
    return features


def run(args: argparse.Namespace) -> int:
    keys = _obs_keys(args.obs_key)
    if args.data_command == "info":
        info = inspect(args.file, keys)
        if args.json:
            print(json.dumps(info, indent=2))
        else:
            print(_format_lerobot_info(info) if "features" in info else _format_info(info))
        return 0
    lerobot = {
        "lerobot_features": _features(args.feature),
        "lerobot_rotation": args.rotation,
        "lerobot_action_rotation": args.action_rotation,
    }
    problems = check(
        args.file,
        keys,
        args.filter_key,
        "absolute" if args.absolute else "auto",
        read_images=not args.skip_images,
        lerobot=lerobot,
    )
    if problems:
        for line in problems:
            print(line, file=sys.stderr)
        print(f"{args.file}: {len(problems)} problem(s)", file=sys.stderr)
        return 1
    info = inspect(args.file, keys)
    kind = f"{info['format']}, {info['fps']:g} fps" if "features" in info else f"actions {info['action_kind']}"
    print(f"{args.file}: ok ({info['n_demos']} demos, {info['n_steps']} steps, {kind})")
    return 0


def _convention_text(convention: str, why: str) -> str:
    way = "upright" if convention == "opencv" else "upside down, flipped when loaded"
    return f"{convention} ({way}): {why}"


def _format_info(info: dict) -> str:
    lines = [
        f"file:      {info['path']}",
        f"env:       {info['env_name']} (controller: {info['controller']})",
        f"demos:     {info['n_demos']}  steps: {info['n_steps']}  length min/mean/max: "
        f"{info['length_min']}/{info['length_mean']:.1f}/{info['length_max']}",
        f"actions:   {info['action_kind']}",
        f"images:    {_convention_text(*info['image_convention'])}",
        f"demo keys: {', '.join(info['demo_keys'])}",
        "obs:",
    ]
    for key, item in sorted(info["obs"].items()):
        lines.append(f"  {key:32s} {str(tuple(item['step_shape'])):16s} {item['dtype']}")
    masks = ", ".join(f"{k} ({v} demos)" for k, v in info["masks"].items()) or "none"
    lines.append(f"masks:     {masks}")
    return "\n".join(lines)


def _format_lerobot_info(info: dict) -> str:
    lines = [
        f"dataset:   {info['path']}",
        f"format:    {info['format']}  robot: {info['robot_type']}  fps: {info['fps']:g}",
        f"episodes:  {info['n_demos']}  frames: {info['n_steps']}  length min/mean/max: "
        f"{info['length_min']}/{info['length_mean']:.1f}/{info['length_max']}  data files: {info['data_files']}",
        "features:",
    ]
    for key, item in info["features"].items():
        lines.append(f"  {key:32s} {str(tuple(item['shape'])):16s} {item['dtype']}")
    for key, video in info["videos"].items():
        what = video.get("error") or f"{video['codec']} {video['width']}x{video['height']} {video['pix_fmt']}"
        lines.append(f"video:     {key}: {what} ({video['files']} file(s))")
    lines.append(f"splits:    {', '.join(f'{k} ({v})' for k, v in info['splits'].items()) or 'none'}")
    mapping = info["stored_mapping"]
    lines.append(
        "mapping:   "
        + (
            f"stored by isp export: {mapping}"
            if mapping
            else "none stored: give one to train (data.lerobot_features=...)"
        )
    )
    return "\n".join(lines)
