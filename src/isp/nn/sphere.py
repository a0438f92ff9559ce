"""From image features to world-frame spherical-harmonic coefficients (paper Sec. 4.1, App. A-B).

Frames. The camera frame is taken to be the hand frame: the optical axis is hand +z (the approach
axis, along which robosuite's ``eye_in_hand`` camera looks), and the image axes are

* image column index, left -> right  =  hand +y,
* image row index, top -> bottom     =  hand -x,

which is robosuite's eye-in-hand camera (``quat="0 0.707108 0.707108 0"`` in the hand body: camera
x = hand y, camera up = hand x) for upright images (``IMAGE_CONVENTION = "opencv"``, row 0 on
top). Images stored upside down (robosuite's default "opengl" convention) are mirrored with respect
to this frame and must be flipped first. Normalised image coordinates are ``(a, b)`` in
``[-1, 1]^2`` along columns and rows; the orthographic image point of a unit vector p in the camera
frame is ``(a, b) = (p_y, -p_x)``.

Rolls. ``torch.rot90(image, k, dims=(-2, -1))`` (counter-clockwise as displayed) rotates the image
content by ``g = Rz(-k * 90 deg)`` about the optical axis, i.e. the camera rolled by ``Rz(+k * 90
deg)``: Proposition 2 pairs it with ``R_x -> R_x g^-1 = R_x Rz(k * 90 deg)`` (checked against a
MuJoCo render of a camera with robosuite's mounting, rolled by Rz(+90 deg) in the hand frame).
Rolls by 45 degrees are only approximate: besides the pixel grid of the CNN, the hemisphere grid
has 4-fold symmetry only (its first rings hold 4, 8, 12 points, which alias harmonics up to lmax),
and the feature map is coarse (7x7), so the projection and transform alone are not 45-degree
equivariant even for smooth features.

Pipeline of :class:`ImageToSphereEncoder` (N = B * T images):

1. C8 CNN (:mod:`isp.nn.image_encoder`): (N, 3, S, S) -> invariant features (N, C, s, s).
2. Learned orthographic projection onto the HEALPix hemisphere about +z (P points):
   ``Phi[n, c, p] = sum_q W[p, q] F[n, c, q]``, one weight per (point, map cell) shared over
   channels, then ReLU. W is tied over quarter turns (``W[g p, sigma q] = W[p, q]`` for the map
   rotation sigma = rot90 and g = Rz(-90 deg)), so a rot90 of the map rotates Phi exactly.
3. Harmonic transform: ``c = Phi @ Y / P`` with Y (P, (lmax+1)^2) the real spherical harmonics
   (component normalisation) of the points: coefficients of Phi in the camera frame. The 1/P (a
   quadrature mean, c_00 = mean of Phi) keeps coefficients at the scale of the signal; the published
   code's 1/sqrt(P) makes them sqrt(P) = 20 times larger, which inflates the U-Net's FiLM
   conditioning at initialisation. The two differ by a constant only.
4. Equivariance correction (Proposition 1): ``c_l -> D^l(R_x) c_l`` with R_x the hand orientation
   in the world frame; the signal is then expressed in the world frame.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from isp.geometry.grids import healpix_hemisphere, quarter_turn_permutation
from isp.geometry.harmonics import sh_dim, spherical_harmonics, wigner_D_blocks
from isp.nn.image_encoder import C8ImageEncoder


def orthographic_image_points(points: torch.Tensor) -> torch.Tensor:
    """(P, 3) unit vectors in the camera frame -> (P, 2) image coordinates ``(a, b) = (p_y, -p_x)``."""
    return torch.stack([points[:, 1], -points[:, 0]], -1)


def map_cell_centres(size: int, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """(size * size, 2) ``(a, b)`` centres of the cells of a square map in [-1, 1]^2, row-major."""
    centres = (2 * torch.arange(size, dtype=dtype) + 1) / size - 1
    b, a = torch.meshgrid(centres, centres, indexing="ij")
    return torch.stack([a.flatten(), b.flatten()], -1)


class OrthographicProjection(nn.Module):
    """Learned linear lift of a square feature map onto the hemisphere: (N, C, s, s) -> (N, C, P).

    One weight per (sphere point, map cell), shared over channels, learned once per quarter-turn
    orbit of pairs (P s^2 / 4 parameters). Initialised as a Gaussian of width ``sigma`` (in [-1, 1]
    image coordinates) about each point's orthographic image point, normalised to sum 1 per point.
    Exact for any weights: ``proj(rot90(F, k))[..., g p] = proj(F)[..., p]`` with ``g = Rz(-k * 90 deg)``,
    i.e. turning the map turns the signal by g.
    """

    def __init__(self, map_size: int, nside: int = 8, sigma: float = 0.2) -> None:
        super().__init__()
        if map_size < 1:
            raise ValueError(f"OrthographicProjection: map_size must be >= 1, got {map_size}")
        points = healpix_hemisphere(nside)
        n_points, n_cells = len(points), map_size * map_size
        self.map_size = map_size
        # g = Rz(-90 deg) on the points: g p_i = p_{point_turn[i]}
        point_turn = torch.argsort(quarter_turn_permutation(points))
        # sigma = rot90 on the cells: content of cell q moves to cell cell_turn[q]
        cell_turn = torch.argsort(torch.rot90(torch.arange(n_cells).view(map_size, map_size), 1, (0, 1)).flatten())
        # each pair's orbit under (p, q) -> (g p, sigma q), named by its smallest flat index
        representative = torch.full((n_points, n_cells), n_points * n_cells)
        p, q = torch.arange(n_points), torch.arange(n_cells)
        for _ in range(4):
            representative = torch.minimum(representative, p[:, None] * n_cells + q[None, :])
            p, q = point_turn[p], cell_turn[q]
        if not (torch.equal(p, torch.arange(n_points)) and torch.equal(q, torch.arange(n_cells))):
            raise AssertionError("quarter turns of the grid or map do not have order 4")
        unique, orbit = torch.unique(representative, return_inverse=True)
        self.register_buffer("points", points, persistent=False)  # float64
        self.register_buffer("orbit", orbit, persistent=False)  # (P, s^2) -> parameter index

        initial = self.gaussian_weights(points, map_size, sigma)
        tied = initial.flatten()[unique]
        if not torch.allclose(tied[orbit], initial, atol=1e-12):
            raise AssertionError("the Gaussian initialisation is not invariant under the quarter-turn tie")
        self.weight = nn.Parameter(tied.to(torch.get_default_dtype()))

    @staticmethod
    def gaussian_weights(points: torch.Tensor, map_size: int, sigma: float) -> torch.Tensor:
        """(P, s^2) ``exp(-|x_q - x(p)|^2 / (2 sigma^2))`` normalised to sum 1 over the cells q."""
        distance2 = (map_cell_centres(map_size)[None] - orthographic_image_points(points.double())[:, None]).square()
        weights = torch.exp(-distance2.sum(-1) / (2 * sigma**2))
        return weights / weights.sum(-1, keepdim=True)

    def matrix(self) -> torch.Tensor:
        """The full (P, s^2) projection matrix built from the tied weights."""
        return self.weight[self.orbit]

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """(N, C, s, s) -> (N, C, P)."""
        if features.ndim != 4 or features.shape[-2:] != (self.map_size, self.map_size):
            raise ValueError(
                f"OrthographicProjection: expected features (N, C, {self.map_size}, {self.map_size}), "
                f"got {tuple(features.shape)}"
            )
        return features.flatten(2) @ self.matrix().transpose(0, 1)


class HarmonicTransform(nn.Module):
    """Sphere signal on P points -> real SH coefficients: ``(N, C, P) @ Y / P -> (N, C, (lmax+1)^2)``."""

    def __init__(self, points: torch.Tensor, lmax: int) -> None:
        super().__init__()
        self.lmax = lmax
        basis = spherical_harmonics(points.double(), lmax, normalization="component") / len(points)
        # kept in float64 (cast at use), so a model converted to float64 has exact constants
        self.register_buffer("basis", basis, persistent=False)

    def forward(self, signal: torch.Tensor) -> torch.Tensor:
        return signal @ self.basis.to(signal.dtype)


def equivariance_correction(coefficients: torch.Tensor, rotations: torch.Tensor, lmax: int) -> torch.Tensor:
    """``c_l -> D^l(R) c_l`` per sample: (N, C, (lmax+1)^2), (N, 3, 3) -> (N, C, (lmax+1)^2)."""
    # Wigner matrices in the wider of the two dtypes (never in half precision when only the features are)
    dtype = torch.promote_types(rotations.dtype, coefficients.dtype)
    wigner = wigner_D_blocks(rotations.to(dtype), lmax).to(coefficients.dtype)  # (N, d, d)
    return torch.bmm(coefficients, wigner.transpose(1, 2))


class ImageToSphereEncoder(nn.Module):
    """Eye-in-hand image + hand orientation -> world-frame SH coefficients of a hemisphere signal.

    ``forward(images (N, 3, S, S) float, rotations (N, 3, 3)) -> (N, out_channels, (lmax+1)^2)``,
    N = B * T; ``rotations`` are the hand orientations R_x in the world frame (from ``eef_quat``).
    Properties (float64, tested): Proposition 1 ``forward(I, g R) = D(g) forward(I, R)`` for any g in
    SO(3); Proposition 2 ``forward(rot90(I, k), R Rz(k * 90 deg)) = forward(I, R)`` exactly, and
    approximately for 45-degree rolls. The camera frame is the hand frame (see the module docstring).

    Args:
        image_shape: (C, S, S) of the images as the network takes them (after cropping).
        channels: regular fields of the CNN's lifting layer and 4 stages.
        out_channels: invariant CNN channels = channels of the sphere signal.
        nside: HEALPix resolution of the hemisphere (8: 400 points).
        lmax: band limit of the coefficients.
        sigma: width of the projection's Gaussian initialisation in [-1, 1] image coordinates.
        generator: seeds the CNN weights.
        field_norm: the CNN's per-field normalisation (:class:`isp.nn.image_encoder.FieldNorm`).
        pools: the CNN's 2x poolings (3 as published; fewer give a finer map to project).
        activation: the CNN's pointwise nonlinearity, also applied to the projected signal
            (:data:`isp.nn.image_encoder.ENCODER_ACTIVATIONS`; published: relu).
    """

    def __init__(
        self,
        image_shape: Sequence[int] = (3, 76, 76),
        channels: Sequence[int] = (16, 16, 32, 64, 128),
        out_channels: int = 1024,
        nside: int = 8,
        lmax: int = 6,
        sigma: float = 0.2,
        generator: torch.Generator | None = None,
        field_norm: bool = False,
        pools: int = 3,
        activation: str = "relu",
    ) -> None:
        super().__init__()
        image_shape = tuple(int(s) for s in image_shape)
        if len(image_shape) != 3 or image_shape[1] != image_shape[2]:
            raise ValueError(f"ImageToSphereEncoder: image_shape must be (C, S, S), got {image_shape}")
        self.image_shape = image_shape
        self.lmax = lmax
        self.out_channels = int(out_channels)
        self.cnn = C8ImageEncoder(
            channels,
            out_channels,
            in_channels=image_shape[0],
            generator=generator,
            field_norm=field_norm,
            pools=pools,
            activation=activation,
        )
        self.map_size = C8ImageEncoder.output_size(image_shape[1], pools)
        if self.map_size < 1:
            raise ValueError(f"ImageToSphereEncoder: image side {image_shape[1]} is too small for {pools} poolings")
        self.projection = OrthographicProjection(self.map_size, nside, sigma)
        self.harmonics = HarmonicTransform(self.projection.points, lmax)

    @property
    def sh_dim(self) -> int:
        return sh_dim(self.lmax)

    def sphere_signal(self, images: torch.Tensor) -> torch.Tensor:
        """(N, 3, S, S) -> (N, C, P) the CNN's nonlinearity (ReLU as published) of the projected
        features, camera frame."""
        if images.ndim != 4 or tuple(images.shape[1:]) != self.image_shape or not images.is_floating_point():
            expected = ", ".join(map(str, self.image_shape))
            raise ValueError(
                f"ImageToSphereEncoder: expected float images (N, {expected}), got {tuple(images.shape)} {images.dtype}"
            )
        return self.cnn.act(self.projection(self.cnn(images)))

    def camera_coefficients(self, images: torch.Tensor) -> torch.Tensor:
        """(N, 3, S, S) -> (N, C, (lmax+1)^2) uncorrected coefficients (camera frame)."""
        return self.harmonics(self.sphere_signal(images))

    def correct(self, coefficients: torch.Tensor, rotations: torch.Tensor) -> torch.Tensor:
        """Camera-frame (N, C, d) and hand orientations (N, 3, 3) -> world-frame (N, C, d)."""
        if rotations.shape != (coefficients.shape[0], 3, 3):
            raise ValueError(
                f"ImageToSphereEncoder: expected rotations ({coefficients.shape[0]}, 3, 3), "
                f"got {tuple(rotations.shape)}"
            )
        return equivariance_correction(coefficients, rotations, self.lmax)

    def forward(self, images: torch.Tensor, rotations: torch.Tensor) -> torch.Tensor:
        """(N, 3, S, S), (N, 3, 3) -> (N, out_channels, (lmax+1)^2) world-frame coefficients."""
        return self.correct(self.camera_coefficients(images), rotations)


__all__ = [
    "orthographic_image_points",
    "map_cell_centres",
    "OrthographicProjection",
    "HarmonicTransform",
    "equivariance_correction",
    "ImageToSphereEncoder",
]
