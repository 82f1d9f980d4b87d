"""Soil backends behind one protocol: rigid ground, Newton implicit MPM (the surrogate comes later)."""
