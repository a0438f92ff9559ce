"""Pure math on tensors (no learned state): rotations, finite groups, grids, harmonics."""
