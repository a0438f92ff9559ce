"""The checks of the raw frames a robot sends the server (its state there is a
:class:`~isp.policies.agent.SeededAgent`: observation history, optional seeded sampling)."""

from __future__ import annotations

import numpy as np

from isp.data.camera import CameraPipeline
from isp.policies.base import OBS_KEYS

FLOAT_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))
QUAT_NORM_TOLERANCE = 1e-2


def validate_frame(frame: dict[str, np.ndarray], camera: CameraPipeline, image_shape: tuple[int, int, int]) -> None:
    """ValueError naming key, shape and dtype for a raw frame the camera + policy cannot take.

    ``image`` must be (H, W, 3) uint8 covering the camera crop, and after the camera at least the
    policy's (h, w); ``eef_pos`` (3,), ``eef_quat`` (4,) unit xyzw, ``gripper_qpos`` (2,) finite floats.
    """
    image = frame["image"]
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"obs 'image': expected an (H, W, 3) uint8 array, got shape {image.shape} dtype {image.dtype}")
    camera.check_input(image.shape, "obs 'image'")
    out_h, out_w = camera.output_size(image.shape[0], image.shape[1])
    _, h, w = image_shape
    if out_h < h or out_w < w:
        raise ValueError(
            f"obs 'image': {image.shape[0]}x{image.shape[1]} gives {out_h}x{out_w} after the camera pipeline "
            f"{camera.to_dict()}, smaller than the policy's {h}x{w}"
        )
    for key, shape in OBS_KEYS.items():
        value = frame[key]
        if value.dtype not in FLOAT_DTYPES or value.shape != shape:
            raise ValueError(
                f"obs {key!r}: expected a float32/float64 array of shape {shape}, got shape {value.shape} dtype {value.dtype}"
            )
        if not np.all(np.isfinite(value)):
            raise ValueError(f"obs {key!r}: contains NaN or inf ({value.tolist()})")
    norm = float(np.linalg.norm(frame["eef_quat"]))
    if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
        raise ValueError(f"obs 'eef_quat': expected a unit quaternion (x, y, z, w), got norm {norm:.4g}")
