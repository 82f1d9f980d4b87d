"""Seeing a run: videos rendered from recordings and the interactive replay."""
