"""Batched tracking environment pieces: terminations (observations and rewards come later)."""
