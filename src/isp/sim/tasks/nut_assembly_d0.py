"""Nut Assembly D0: robosuite's stock ``NutAssembly`` environment (both nuts onto their pegs), unchanged.

Importing robosuite registers it; the module exists so that every task has a module of its name.
"""

from __future__ import annotations

from robosuite.environments.manipulation.nut_assembly import NutAssembly

__all__ = ["NutAssembly"]
