"""The MPM force-depth reference curves shipped in the package (src/softtrack/data/fidelity/*.json):
listing, loading, lookup by settings hash, and the loading force at given sole depths.

A file holds a force-depth case's curves with its settings (``force_depth.case_settings``), their
SHA-256, the command, the code revision and the wall time (``scripts/ship_probe_curve.py``).
"""

from __future__ import annotations

import json
from importlib import resources

import numpy as np

from softtrack.errors import InputError


def _folder():
    return resources.files("softtrack").joinpath("data", "fidelity")


def shipped_curves() -> list[str]:
    """Names (file stems) of the shipped curves."""
    return sorted(p.name[:-5] for p in _folder().iterdir() if p.name.endswith(".json"))


def load_curve(name: str) -> dict:
    if name not in shipped_curves():
        raise InputError(f"no shipped curve {name!r}; choose from {', '.join(shipped_curves())}")
    return json.loads(_folder().joinpath(f"{name}.json").read_text())


def shipped_by_hash() -> dict[str, dict]:
    """Every shipped curve by its settings hash."""
    docs = [load_curve(n) for n in shipped_curves()]
    return {doc["settings_sha256"]: doc for doc in docs}


def loading_force(case: dict, depths_m, window_s: float = 0.05) -> list[float | None]:
    """Mean loading-branch force (N) at each sole depth (m) over ``window_s`` of travel (None: not reached)."""
    (v,) = case["vertical"]
    n = v["loading_samples"]
    d, f = -np.array(v["sole_z_m"][:n]), np.array(v["force_z_n"][:n])
    half = window_s * v["speed_mps"] / 2
    return [float(f[np.abs(d - z) <= half].mean()) if np.any(np.abs(d - z) <= half) else None for z in depths_m]
