"""Articulated dynamics backends (MuJoCo on the CPU)."""
