"""Equivariant layers; constants (grids, Wigner matrices) are buffers built in __init__."""
