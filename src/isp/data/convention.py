"""Which way up a file's camera images are stored.

robosuite renders with OpenGL's origin at the bottom-left unless its ``IMAGE_CONVENTION`` macro is
set to ``"opencv"``, so robomimic and MimicGen datasets hold upside-down images. Flipping them
vertically is a mirror, and a mirror reverses the sense of a camera roll: ISP's equivariance
correction (Proposition 2) would then turn the sphere signal the wrong way. The data pipeline
therefore stores every image upright, as the simulator and a real camera deliver them.
"""

from __future__ import annotations

from isp.data.config import IMAGE_CONVENTIONS
from isp.errors import DatasetError

ROBOSUITE_ENV_TYPE = 1


def image_convention(setting: str, env_args: dict | None, path: str = "<file>") -> tuple[str, str]:
    """(``"opencv"`` = upright or ``"opengl"`` = upside down, the reason) for a file's images.

    ``setting`` other than ``"auto"`` wins. Otherwise: files written by this project say so in
    ``env_args["isp"]["image_convention"]``; other robosuite files (``env_args["type"] == 1``) use
    robosuite's default ``"opengl"``; files without ``env_args`` (e.g. real-robot recordings) are
    taken as upright.
    """
    if setting not in IMAGE_CONVENTIONS:
        raise DatasetError(f"image convention must be one of {IMAGE_CONVENTIONS}, got {setting!r}")
    if setting != "auto":
        return setting, "set by data.image_convention"
    if not env_args:
        return "opencv", "no env_args: images taken as stored (upright)"
    stated = (env_args.get("isp") or {}).get("image_convention")
    if stated is not None:
        for convention in IMAGE_CONVENTIONS[1:]:
            if str(stated).startswith(convention):
                return convention, "stated in env_args['isp']['image_convention']"
        raise DatasetError(f"{path}: data/env_args: isp.image_convention {stated!r} is neither 'opencv' nor 'opengl'")
    if env_args.get("type") == ROBOSUITE_ENV_TYPE:
        return "opengl", (
            "a robosuite file that does not state its convention: robosuite's default (upside down, as in robomimic "
            "and MimicGen downloads); set data.image_convention=opencv if its images are upright"
        )
    return "opencv", f"env_args of type {env_args.get('type')!r} (not robosuite): images taken as stored (upright)"


__all__ = ["IMAGE_CONVENTIONS", "image_convention"]
