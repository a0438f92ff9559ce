"""MimicGen's ThreePieceAssembly D0 rebuilt on stock robosuite 1.5 from primitive boxes only.

Three rigid pieces, all in robosuite's red-wood texture (MimicGen's sizes, built from voxels of edge
``2 * unit``; listed as merged boxes, which is the same solid):

* ``base`` (unit 0.019 m): a 5 x 5 x 1 voxel plate (0.19 x 0.19 x 0.038 m) with a centred square
  through-hole of 3 x 3 voxels (0.114 m); heavy (density 10000), fixed at the table centre, yaw 0.
* ``piece_1`` (unit 0.017 m): a 3 x 3 x 1 voxel plate (0.102 m square, 0.034 m thick) that fits the
  hole with 6 mm play per side, with a 1 x 3 x 2 voxel ridge (0.034 wide, 0.068 tall) along its
  local y axis on top.
* ``piece_2`` (unit 0.02 m): an inverted U (0.12 m square, 0.16 m tall): two 1 x 3 x 2 voxel legs
  either side of a 0.04 m slot along local y (the ridge fits it with 3 mm play per side), a
  3 x 3 x 1 voxel roof and a 1-voxel (0.04 m) handle cube on top.

D0 initial states: the base at the table centre; each piece uniform in +-0.22 m about the table
centre with yaw pi/2 (so ridge and slot run along world x), placed without bounding-circle overlap.
Success (MimicGen): piece 1 within 2 cm of the base in x-y and not grasped, and piece 2 within
2 cm of piece 1 in x-y, its centre within 2 cm of ``base_z + 4 * 0.02`` in height, not grasped.

All three pieces are free bodies, so an episode is fully described by the MuJoCo state.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from robosuite.models.objects import CompositeObject, MujocoObject
from robosuite.utils.mjcf_utils import CustomMaterial

from isp.sim.tasks.tabletop import Placement, TabletopTask, textured

# (lower voxel corner, upper voxel corner), integer voxel indices (x, y, z) in the piece's bounding box
Block = tuple[tuple[int, int, int], tuple[int, int, int]]

BASE_UNIT, PIECE_1_UNIT, PIECE_2_UNIT = 0.019, 0.017, 0.02
BASE_VOXELS = (5, 5, 1)
BASE_BLOCKS: tuple[Block, ...] = (  # the ring around the 3 x 3 hole at voxels 1..3
    ((0, 0, 0), (5, 1, 1)),
    ((0, 4, 0), (5, 5, 1)),
    ((0, 1, 0), (1, 4, 1)),
    ((4, 1, 0), (5, 4, 1)),
)
PIECE_1_VOXELS = (3, 3, 3)
PIECE_1_BLOCKS: tuple[Block, ...] = (
    ((0, 0, 0), (3, 3, 1)),  # plate
    ((1, 0, 1), (2, 3, 3)),  # ridge along local y
)
PIECE_2_VOXELS = (3, 3, 4)
PIECE_2_BLOCKS: tuple[Block, ...] = (
    ((0, 0, 0), (1, 3, 2)),  # leg
    ((2, 0, 0), (3, 3, 2)),  # leg (the slot between them runs along local y)
    ((0, 0, 2), (3, 3, 3)),  # roof
    ((1, 1, 3), (2, 2, 4)),  # handle
)
DENSITIES = {"base": 10000.0, "piece_1": 100.0, "piece_2": 100.0}


def block_object(
    name: str, unit: float, voxels: Sequence[int], blocks: Sequence[Block], material: CustomMaterial, density: float
) -> CompositeObject:
    """A free rigid body made of boxes on a voxel grid of edge ``2 * unit``; the body origin is the centre
    of the ``voxels`` (nx, ny, nz) bounding box, ``total_size = unit * voxels`` (half extents)."""
    locations, sizes, names = [], [], []
    for i, (lo, hi) in enumerate(blocks):
        lo_a, hi_a = np.asarray(lo), np.asarray(hi)
        if np.any(hi_a <= lo_a) or np.any(lo_a < 0) or np.any(hi_a > np.asarray(voxels)):
            raise ValueError(f"{name}: block {i} {lo}..{hi} is empty or outside the {tuple(voxels)} voxel grid")
        locations.append(tuple(2.0 * unit * lo_a))  # corner of the block, from the bounding box's corner
        sizes.append(tuple(unit * (hi_a - lo_a)))  # half extents
        names.append(f"block{i}")
    obj = CompositeObject(
        name=name,
        total_size=[unit * n for n in voxels],
        geom_types=["box"] * len(blocks),
        geom_sizes=sizes,
        geom_locations=locations,
        geom_names=names,
        geom_materials=[material.name] * len(blocks),
        density=density,
        locations_relative_to_center=False,
        obj_types="all",
    )
    obj.append_material(material)
    return obj


class ThreePieceAssembly_D0(TabletopTask):
    """Insert piece 1 into the base's hole, then put piece 2 over piece 1's ridge (MimicGen D0)."""

    PIECE_RANGE = 0.22  # m, half-width of the square each piece is drawn from
    PIECE_YAW = 1.5708  # rad, MimicGen's fixed z-rotation of both pieces
    XY_THRESHOLD = 0.02
    Z_THRESHOLD = 0.02
    GRIPPER_TARGETS = ("piece_1", "piece_2")

    def make_objects(self) -> dict[str, MujocoObject]:
        red = textured("WoodRed", "redwood")
        self.base = block_object("base", BASE_UNIT, BASE_VOXELS, BASE_BLOCKS, red, DENSITIES["base"])
        self.piece_1 = block_object("piece_1", PIECE_1_UNIT, PIECE_1_VOXELS, PIECE_1_BLOCKS, red, DENSITIES["piece_1"])
        self.piece_2 = block_object("piece_2", PIECE_2_UNIT, PIECE_2_VOXELS, PIECE_2_BLOCKS, red, DENSITIES["piece_2"])
        return {obj.name: obj for obj in (self.base, self.piece_1, self.piece_2)}

    def placements(self) -> dict[str, Placement]:
        piece = Placement(
            x=(-self.PIECE_RANGE, self.PIECE_RANGE),
            y=(-self.PIECE_RANGE, self.PIECE_RANGE),
            rotation=(self.PIECE_YAW, self.PIECE_YAW),
            z_offset=0.001,
        )
        return {
            "base": Placement(x=(0.0, 0.0), y=(0.0, 0.0), rotation=(0.0, 0.0), z_offset=0.001),
            "piece_1": piece,
            "piece_2": piece,
        }

    def _check_first_piece_is_assembled(self) -> bool:
        """Piece 1 within ``XY_THRESHOLD`` of the base in x-y and not grasped."""
        near = np.linalg.norm(self.position("piece_1")[:2] - self.position("base")[:2]) < self.XY_THRESHOLD
        return bool(near and not self.grasped(self.piece_1))

    def _check_second_piece_is_assembled(self) -> bool:
        """Piece 1 assembled, piece 2 within ``XY_THRESHOLD`` of piece 1 in x-y, its centre within
        ``Z_THRESHOLD`` of ``base_z + 4 * piece_2 unit``, and piece 2 not grasped."""
        p1, p2, base = self.position("piece_1"), self.position("piece_2"), self.position("base")
        z_goal = base[2] + 4 * PIECE_2_UNIT
        return bool(
            self._check_first_piece_is_assembled()
            and np.linalg.norm(p2[:2] - p1[:2]) < self.XY_THRESHOLD
            and abs(p2[2] - z_goal) < self.Z_THRESHOLD
            and not self.grasped(self.piece_2)
        )

    def _get_partial_task_metrics(self) -> dict[str, bool]:
        return {
            "first_piece_assembled": self._check_first_piece_is_assembled(),
            "task": self._check_second_piece_is_assembled(),
        }

    def _check_success(self) -> bool:
        return self._check_second_piece_is_assembled()


__all__ = ["ThreePieceAssembly_D0", "block_object"]
