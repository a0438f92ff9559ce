"""Lift: robosuite's stock ``Lift`` environment (one cube, lifted off the table), unchanged.

Importing robosuite registers it; the module exists so that every task has a module of its name.
"""

from __future__ import annotations

from robosuite.environments.manipulation.lift import Lift

__all__ = ["Lift"]
