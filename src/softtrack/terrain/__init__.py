"""Terrain: families (this file), the tiled map, patch geometry, depth and placement."""

from softtrack.terrain.families import EVALUATION_FAMILIES, FAMILIES, TRAINING_FAMILIES, check_families

__all__ = ["EVALUATION_FAMILIES", "FAMILIES", "TRAINING_FAMILIES", "check_families"]
