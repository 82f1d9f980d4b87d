"""The SoilBackend protocol (DESIGN.md): what the host-soil coupling needs from a soil model.

Rigid ground needs no backend (the host's own contacts); Newton MPM (`mpm.MPMSoil`) and the
surrogate (`surrogate.SurrogateSoil`) implement this, so an experiment changes backend by one
flag (`--soil rigid|mpm|surrogate`).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class SoilBackend(Protocol):
    name: str
    n_envs: int
    body_names: list[str]

    def step(self, links, collider_mass: np.ndarray | None = None) -> np.ndarray:
        """One 5 ms material step from link states (softtrack.soil.mpm.LinkStates): wrenches (N, B, 6),
        world-frame force and torque about each link's COM, to apply during the next host tick."""

    def contact_force(self) -> np.ndarray:
        """Material force magnitude per environment and link (N, B) of the last step."""

    def reset(self, env_ids) -> None:
        """Rebuild only these environments' material (others untouched) and clear their wrenches."""

    def world_digest(self, env: int) -> str:
        """Hash of one environment's material state (selective-reset checks)."""

    def describe(self) -> dict:
        """Every effective parameter, defaults included, read back from the engine where there is one."""
