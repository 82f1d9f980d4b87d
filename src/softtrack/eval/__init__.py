"""Evaluation protocol, metrics and (later) acceptance gates."""
