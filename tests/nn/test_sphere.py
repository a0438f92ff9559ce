"""Projection, harmonic transform and equivariance correction: Propositions 1 and 2 in float64."""

import math

import pytest
import torch

from isp.geometry.grids import healpix_hemisphere
from isp.geometry.harmonics import sh_dim, wigner_D_blocks
from isp.geometry.rotations import random_rotations, rotation_about_z
from isp.nn.sphere import (
    HarmonicTransform,
    ImageToSphereEncoder,
    OrthographicProjection,
    equivariance_correction,
    map_cell_centres,
    orthographic_image_points,
)

TINY = dict(channels=(2, 2, 2, 3, 3), out_channels=5, nside=4, lmax=4)


def relative(a: torch.Tensor, b: torch.Tensor) -> float:
    return ((a - b).norm() / b.norm()).item()


def turn_index(points: torch.Tensor, rotation: torch.Tensor) -> torch.Tensor:
    """``index[i]`` with ``rotation @ points[i] == points[index[i]]`` (checked)."""
    distance = (points @ rotation.T)[:, None] - points[None]
    index = distance.norm(dim=-1).argmin(-1)
    assert (points[index] - points @ rotation.T).abs().max() < 1e-12
    return index


def smooth_image(size: int, angle: float, seed: int = 1) -> torch.Tensor:
    """(1, 3, S, S) Gaussian blobs inside a disc, rotated by ``angle`` in torch.rot90's sense."""
    g = torch.Generator().manual_seed(seed)
    centres = (torch.rand(6, 2, generator=g, dtype=torch.float64) - 0.5) * size * 0.5
    amplitude = torch.rand(3, 6, generator=g, dtype=torch.float64)
    offsets = torch.arange(size, dtype=torch.float64) - (size - 1) / 2
    dy, dx = torch.meshgrid(offsets, offsets, indexing="ij")
    c, s = math.cos(angle), math.sin(angle)
    ry, rx = c * dy + s * dx, -s * dy + c * dx
    blobs = torch.exp(
        -((ry[None] - centres[:, :1, None]) ** 2 + (rx[None] - centres[:, 1:, None]) ** 2) / (2 * (size / 10) ** 2)
    )
    disc = torch.sigmoid((0.45 * size - torch.sqrt(dy**2 + dx**2)) / 1.5)
    return (torch.einsum("ck,kyx->cyx", amplitude, blobs) * disc)[None]


@pytest.fixture
def encoder(generator) -> ImageToSphereEncoder:
    return ImageToSphereEncoder(image_shape=(3, 60, 60), generator=generator, **TINY).double()


def test_image_points_and_cells():
    points = healpix_hemisphere(8)
    image = orthographic_image_points(points)
    assert image.norm(dim=-1).max() <= 1 + 1e-12  # the hemisphere projects into the unit disc
    assert torch.allclose(image[:, 0], points[:, 1]) and torch.allclose(image[:, 1], -points[:, 0])
    cells = map_cell_centres(7)
    assert cells.shape == (49, 2)
    assert torch.allclose(cells[0], torch.tensor([-6 / 7, -6 / 7], dtype=torch.float64))
    assert torch.allclose(cells[1], torch.tensor([-4 / 7, -6 / 7], dtype=torch.float64))  # row-major: a varies first


@pytest.mark.parametrize("map_size", [3, 4, 7])
def test_projection_initialisation_is_a_normalised_gaussian(map_size):
    projection = OrthographicProjection(map_size, nside=8, sigma=0.2).double()
    weights = projection.matrix()
    points = projection.points
    assert weights.shape == (400, map_size**2)
    assert projection.weight.numel() == 400 * map_size**2 // 4  # one parameter per quarter-turn orbit
    assert torch.allclose(weights.sum(-1), torch.ones(400, dtype=torch.float64), atol=1e-12)
    distance = (map_cell_centres(map_size)[None] - orthographic_image_points(points)[:, None]).norm(dim=-1)
    nearest = distance.argmin(-1)
    peak = weights.max(-1).values
    assert torch.allclose(weights.gather(1, nearest[:, None]).squeeze(1), peak, atol=1e-14)
    # the point straight ahead (first HEALPix ring) looks at the centre of the map
    expected = OrthographicProjection.gaussian_weights(points, map_size, 0.2)
    assert torch.allclose(weights, expected, atol=1e-15)
    if map_size == 7:
        centre_ring = points[:, 2] > 0.99
        assert (nearest[centre_ring] == 24).all()


@pytest.mark.parametrize("map_size", [3, 4, 7])
def test_projection_turns_exactly_with_the_map(map_size, generator):
    projection = OrthographicProjection(map_size, nside=4).double()
    with torch.no_grad():  # any weights, not only the symmetric initialisation
        projection.weight.normal_(generator=generator)
    features = torch.randn(2, 3, map_size, map_size, generator=generator, dtype=torch.float64)
    signal = projection(features)
    points = projection.points
    for k in range(1, 4):
        g = rotation_about_z(-k * math.pi / 2)  # rot90(map, k) turns the content by Rz(-k 90 deg)
        index = turn_index(points, g)
        turned = projection(torch.rot90(features, k, (-2, -1)))
        expected = torch.empty_like(signal)
        expected[..., index] = signal  # value at p moves to g p
        assert relative(turned, expected) <= 1e-13
        wrong = torch.empty_like(signal)
        wrong[..., turn_index(points, g.T)] = signal
        if k != 2:
            assert relative(turned, wrong) > 1e-2


def test_harmonic_transform_is_component_normalised_and_turns_exactly(generator):
    points = healpix_hemisphere(8)
    transform = HarmonicTransform(points, lmax=6)
    basis = transform.basis  # (P, 49) = Y / P
    assert basis.shape == (400, sh_dim(6)) and basis.dtype == torch.float64
    start = 0
    for l in range(7):
        block = basis[:, start : start + 2 * l + 1] * 400
        assert torch.allclose(block.square().sum(-1), torch.full((400,), 2.0 * l + 1, dtype=torch.float64))
        start += 2 * l + 1
    signal = torch.randn(3, 2, 400, generator=generator, dtype=torch.float64)
    g = rotation_about_z(math.pi / 2)
    turned = torch.empty_like(signal)
    turned[..., turn_index(points, g)] = signal  # (g f)(p) = f(g^-1 p)
    expected = transform(signal) @ wigner_D_blocks(g, 6).T
    assert relative(transform(turned), expected) <= 1e-13


def test_correction_is_batched_wigner(generator):
    coefficients = torch.randn(4, 3, sh_dim(3), generator=generator, dtype=torch.float64)
    rotations = random_rotations(4, generator)
    corrected = equivariance_correction(coefficients, rotations, 3)
    for n in range(4):
        assert torch.allclose(corrected[n], coefficients[n] @ wigner_D_blocks(rotations[n], 3).T, atol=1e-13)
    identity = torch.eye(3, dtype=torch.float64).expand(4, 3, 3)
    assert torch.allclose(equivariance_correction(coefficients, identity, 3), coefficients, atol=1e-14)


def test_proposition_1_continuous_world_rotations(encoder, generator):
    """coeffs(I, g R_x) = D(g) coeffs(I, R_x) for random g in SO(3)."""
    images = torch.rand(2, 3, 60, 60, generator=generator, dtype=torch.float64)
    rotations = random_rotations(2, generator)
    out = encoder(images, rotations)
    assert out.shape == (2, 5, sh_dim(4))
    errors = []
    for g in random_rotations(3, generator):
        rotated = encoder(images, g @ rotations)
        errors.append(relative(rotated, out @ wigner_D_blocks(g, 4).T))
        assert relative(rotated, out) > 1e-3  # it does move
    print(f"\nProposition 1, random world rotations: max relative error {max(errors):.1e}")
    assert max(errors) <= 1e-12


def test_proposition_2_exact_for_quarter_rolls(encoder, generator):
    """coeffs(rot90(I, k), R_x Rz(k 90 deg)) = coeffs(I, R_x): the image turns by g = Rz(-k 90 deg)."""
    images = torch.rand(2, 3, 60, 60, generator=generator, dtype=torch.float64)
    rotations = random_rotations(2, generator)
    out = encoder(images, rotations)
    errors = []
    for k in range(1, 4):
        rolled = encoder(torch.rot90(images, k, (-2, -1)), rotations @ rotation_about_z(k * math.pi / 2))
        errors.append(relative(rolled, out))
    print(f"\nProposition 2, 90/180/270-degree camera rolls: relative errors {[f'{e:.1e}' for e in errors]}")
    assert max(errors) <= 1e-10
    # the roll in the other sense is not a symmetry
    wrong = encoder(torch.rot90(images, 1, (-2, -1)), rotations @ rotation_about_z(-math.pi / 2))
    assert relative(wrong, out) > 1e-3


def test_proposition_2_at_45_degrees_is_reported(generator):
    # a few fields per stage: with 2-3 fields the CNN's own 45-degree error dominates (~40% at the centre)
    encoder = ImageToSphereEncoder(
        image_shape=(3, 76, 76), channels=(4, 4, 8, 8, 16), out_channels=8, generator=generator
    ).double()
    rotations = random_rotations(1, generator)
    image = smooth_image(76, 0.0)
    out = encoder(image, rotations)
    error_90 = relative(encoder(smooth_image(76, math.pi / 2), rotations @ rotation_about_z(math.pi / 2)), out)
    error_45 = relative(encoder(smooth_image(76, math.pi / 4), rotations @ rotation_about_z(math.pi / 4)), out)
    rolled_45 = encoder(smooth_image(76, math.pi / 4), rotations @ rotation_about_z(math.pi / 4))
    error_45_l1 = relative(rolled_45[..., 1:], out[..., 1:])  # without the roll-invariant l = 0 part
    uncorrected = relative(encoder(smooth_image(76, math.pi / 4), rotations), out)
    print(
        f"\nProposition 2 on a smooth 76x76 image (paper grid, lmax 6): 90-degree roll {error_90:.1e}, "
        f"45-degree roll {error_45:.2e} (l >= 1 only: {error_45_l1:.2e}; without the R_x update: {uncorrected:.2e})"
    )
    assert error_90 <= 1e-10
    assert error_45 > 1e-2 and error_45_l1 > 1e-2  # a 45-degree roll is not exact (measured 0.082 and 0.11)
    # the 45-degree update of R_x is the right compensation: better than none and than a quarter turn
    over_turned = relative(encoder(smooth_image(76, math.pi / 4), rotations @ rotation_about_z(math.pi / 2)), out)
    assert error_45 < 0.7 * min(uncorrected, over_turned)


def test_uncorrected_coefficients_are_exposed(encoder, generator):
    images = torch.rand(2, 3, 60, 60, generator=generator, dtype=torch.float64)
    rotations = random_rotations(2, generator)
    camera = encoder.camera_coefficients(images)
    assert torch.allclose(encoder(images, rotations), encoder.correct(camera, rotations), atol=1e-14)
    assert (encoder.sphere_signal(images) >= 0).all()  # ReLU after the projection


def test_paper_size_shapes():
    encoder = ImageToSphereEncoder()
    assert encoder.map_size == 7 and encoder.sh_dim == 49
    assert encoder.projection.matrix().shape == (400, 49)
    with torch.no_grad():
        out = encoder.eval()(torch.rand(1, 3, 76, 76), random_rotations(1, dtype=torch.float32))
    assert out.shape == (1, 1024, 49) and out.dtype == torch.float32


def test_gradients_and_errors(encoder, generator):
    images = torch.rand(2, 3, 60, 60, generator=generator, dtype=torch.float64)
    encoder(images, random_rotations(2, generator)).square().sum().backward()
    assert encoder.projection.weight.grad.abs().sum() > 0
    assert all(p.grad is not None for p in encoder.parameters())
    with pytest.raises(ValueError, match=r"\(N, 3, 60, 60\)"):
        encoder(torch.rand(2, 3, 64, 64, dtype=torch.float64), random_rotations(2))
    with pytest.raises(ValueError, match="float images"):
        encoder(torch.zeros(2, 3, 60, 60, dtype=torch.uint8), random_rotations(2))
    with pytest.raises(ValueError, match="rotations"):
        encoder(images, random_rotations(3))
    with pytest.raises(ValueError, match="image_shape"):
        ImageToSphereEncoder(image_shape=(3, 60, 64))


def _eye_in_hand_quat() -> str:
    """The ``eye_in_hand`` camera's quaternion (w x y z) in the Panda hand body, from robosuite's assets."""
    import importlib.util
    import pathlib
    import xml.etree.ElementTree as ET

    spec = importlib.util.find_spec("robosuite")  # the assets only: importing robosuite is slow
    if spec is None or spec.origin is None:
        pytest.skip("robosuite is not installed")
    xml = pathlib.Path(spec.origin).parent / "models/assets/robots/panda/robot.xml"
    camera = next(c for c in ET.parse(xml).iter("camera") if c.get("name") == "eye_in_hand")
    return camera.get("quat")


def test_image_axes_and_roll_sense_match_a_render_with_robosuite_mounting():
    """Hand +x shows above the image centre, hand +y to its right, and rolling the camera by Rz(+90 deg)
    in the hand frame gives torch.rot90(image, 1): the conventions of the module docstring."""
    mujoco = pytest.importorskip("mujoco")
    mount = torch.tensor([float(v) for v in _eye_in_hand_quat().split()], dtype=torch.float64)
    half = math.sqrt(0.5)
    w1, z1 = half, half  # Rz(+90 deg) = (w, x, y, z) = (cos 45, 0, 0, sin 45), then the mounting
    w2, x2, y2, z2 = mount.tolist()
    rolled = (w1 * w2 - z1 * z2, w1 * x2 - z1 * y2, w1 * y2 + z1 * x2, w1 * z2 + z1 * w2)

    def render(quat) -> torch.Tensor:
        scene = f"""<mujoco><visual><global offwidth="48" offheight="48"/></visual><worldbody>
          <light pos="0 0 -1" dir="0 0 1"/>
          <body name="hand"><camera name="eye" quat="{" ".join(map(str, quat))}" fovy="75"/></body>
          <geom type="sphere" size="0.08" pos="0.3 0 1" rgba="1 0 0 1"/>
          <geom type="sphere" size="0.08" pos="0 0.3 1" rgba="0 1 0 1"/>
          <geom type="box" size="2 2 0.01" pos="0 0 1.5" rgba="0.2 0.2 0.8 1"/></worldbody></mujoco>"""
        model = mujoco.MjModel.from_xml_string(scene)
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        try:
            renderer = mujoco.Renderer(model, 48, 48)
        except Exception as exc:  # no OpenGL context on this machine
            pytest.skip(f"MuJoCo cannot render here: {exc}")
        renderer.update_scene(data, camera="eye")
        return torch.from_numpy(renderer.render().copy()).double().permute(2, 0, 1)  # (3, H, W), row 0 on top

    image = render(mount.tolist())
    red = ((image[0] > 150) & (image[1] < 80)).nonzero().double().mean(0)  # (row, column)
    green = ((image[1] > 150) & (image[0] < 80)).nonzero().double().mean(0)
    centre = (48 - 1) / 2
    # orthographic image points of the hand axes: +x -> (a, b) = (0, -1) (up), +y -> (1, 0) (right)
    expected = orthographic_image_points(torch.eye(3, dtype=torch.float64)[:2])
    assert expected.tolist() == [[0.0, -1.0], [1.0, 0.0]]
    assert red[0] < centre - 5 and abs(red[1] - centre) < 1
    assert green[1] > centre + 5 and abs(green[0] - centre) < 1
    difference = (render(rolled) - torch.rot90(image, 1, (-2, -1))).abs().mean()
    assert difference < 0.5, difference
