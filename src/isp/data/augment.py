"""Sample augmentations: random rotations about world z (pose and actions) and colour jitter (image).

Rotation: a world rotation ``g = Rz(theta)`` about the workspace centre c acts on a sample as in
``isp.geometry.actions`` (``p -> c + g (p - c)``, ``R -> g R``, columns ``r -> g r``; image and
gripper untouched: the eye-in-hand view does not change). Because the position normaliser is
``(p - c) / s`` with one scale, ``normalise(g . x) = g . normalise(x)`` with g about 0 in
normalised units. ``theta ~ U(0, 2 pi)`` is redrawn while any normalised position of the sample
leaves ``[-1, 1]``.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from isp.geometry.actions import rotate_action, rotate_observation
from isp.geometry.rotations import rotation_about_z

LUMA = np.array([0.299, 0.587, 0.114], np.float32)
_MASK64 = (1 << 64) - 1


def _splitmix64(x: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser on uint64 arrays (wrapping arithmetic): a bijective bit mixer."""
    x = x + np.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def sample_uniforms(seed: int, epoch: int, indices: np.ndarray, n: int) -> np.ndarray:
    """(B, n) uniforms in [0, 1) that depend only on (seed, epoch, index, column).

    A counter-based generator (nested SplitMix64 hashing), vectorised over the batch, so a sample's
    augmentation is the same in any batch, worker or resumed run.
    """
    with np.errstate(over="ignore"):
        key = _splitmix64(np.array([seed & _MASK64], np.uint64))
        key = _splitmix64(key ^ np.uint64(epoch & _MASK64))
        rows = _splitmix64(key ^ np.asarray(indices, np.uint64))
        bits = _splitmix64(rows[:, None] ^ _splitmix64(np.arange(n, dtype=np.uint64))[None, :])
    return (bits >> np.uint64(11)).astype(np.float64) * 2.0**-53


def draw_z_angles(uniforms: np.ndarray, offsets: np.ndarray, scale: float) -> np.ndarray:
    """First candidate angle per sample that keeps every ``Rz(theta) (p - c) / scale`` in [-1, 1].

    uniforms (B, tries) -> candidates ``theta = 2 pi u``; offsets (B, K, 3) = ``p - c`` of every
    position of each sample (world units). Returns (B,) angles, NaN where no candidate fits (the
    caller keeps that sample unrotated). Only x and y change under Rz.
    """
    angles = 2.0 * math.pi * uniforms
    cos, sin = np.cos(angles)[:, :, None], np.sin(angles)[:, :, None]  # (B, tries, 1)
    x, y = offsets[:, None, :, 0], offsets[:, None, :, 1]  # (B, 1, K)
    bound = np.maximum(np.abs(cos * x - sin * y), np.abs(sin * x + cos * y)).max(2)  # (B, tries)
    ok = bound <= scale
    first = ok.argmax(1)
    chosen = angles[np.arange(len(angles)), first]
    return np.where(ok.any(1), chosen, np.nan)


def rotate_sample(
    obs: dict[str, torch.Tensor], action: torch.Tensor, angle: float | torch.Tensor, center: tuple[float, float, float]
) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """Rotate ``eef_pos`` (..., T, 3), ``eef_quat`` (..., T, 4) and ``action`` (..., horizon, 10) by
    Rz(angle) about ``center``; ``angle`` is a float or a (B,) tensor for a batch of B samples.

    Computed in float64 and returned in the input dtypes; other observation keys pass through.
    """
    g = rotation_about_z(torch.as_tensor(angle, dtype=torch.float64), dtype=torch.float64)
    if g.ndim == 3:
        g = g[:, None]  # (B, 1, 3, 3) broadcasts over the time axis
    c = torch.tensor(center, dtype=torch.float64)
    pose = {"eef_pos": obs["eef_pos"].double(), "eef_quat": obs["eef_quat"].double()}
    rotated = rotate_observation(pose, g, c)
    out = dict(obs)
    out["eef_pos"] = rotated["eef_pos"].to(obs["eef_pos"].dtype)
    out["eef_quat"] = rotated["eef_quat"].to(obs["eef_quat"].dtype)
    return out, rotate_action(action.double(), g, c).to(action.dtype)


def color_jitter(images: np.ndarray, factors: np.ndarray) -> np.ndarray:
    """(B, T, 3, H, W) uint8 -> jittered copy with per-sample factors (B, 3) = (brightness b,
    contrast c, saturation s), the same for a sample's T frames.

    Applied in this order: ``x -> b x``; ``x -> m + c (x - m)`` with m the frame's mean luma;
    ``x -> y + s (x - y)`` with y the pixel's luma. Composed in closed form,
    ``x' = b m0 (1 - c) + b c (1 - s) y0 + b c s x0`` (x0, y0, m0 of the input), then clipped to
    [0, 255] and rounded.
    """
    b, c, s = (factors[:, i].astype(np.float32)[:, None, None, None, None] for i in range(3))
    x0 = images.astype(np.float32)
    y0 = np.einsum("c,btchw->bthw", LUMA, x0)[:, :, None]
    m0 = y0.mean(axis=(3, 4), keepdims=True)
    out = x0
    out *= b * c * s
    out += b * m0 * (1 - c) + (b * c * (1 - s)) * y0
    np.rint(out, out=out)
    np.clip(out, 0, 255, out=out)
    return out.astype(np.uint8)
