"""The SoilBackend protocol and its vocabulary: what the host-soil coupling needs from a soil model
(docs/protocol.md; report sections 3, 4.3), and the records both sides speak in (collider shapes and
bodies, link states, one environment's world).

Rigid ground needs no backend (the host's own contacts); Newton MPM (`mpm.MPMSoil`) and the
surrogate (`surrogate.SurrogateSoil`) implement this, so an experiment changes backend by one
flag (`--soil rigid|mpm|surrogate`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from softtrack.terrain.geometry import PATCH_X, PATCH_Y, Bed, Rock


@dataclass(frozen=True)
class ColliderShape:
    kind: str  # capsule | sphere | box | mesh (MPM probes only: the sole hull)
    pos: tuple  # in the body frame
    quat_wxyz: tuple
    size: tuple  # capsule (radius, half_length); sphere (radius,); box (hx, hy, hz); mesh: ()
    mesh: tuple = ()  # mesh: (vertices ((x, y, z), ...), triangles ((i, j, k), ...)), outward winding


@dataclass(frozen=True)
class ColliderBody:
    """A host body the material can push: its shapes, and the mass/inertia given to MPM and the coupling."""
    name: str
    shapes: tuple[ColliderShape, ...]
    mass: float
    com: tuple  # in the body frame
    inertia: tuple  # principal moments
    inertia_quat_wxyz: tuple  # principal frame in the body frame


@dataclass
class WorldSpec:
    """One environment's material world: where its patch is and what it is made of."""
    origin_xy: np.ndarray
    strips: tuple
    rocks: tuple[Rock, ...]
    bed: Bed
    patch_x: tuple = PATCH_X
    patch_y: tuple = PATCH_Y


@dataclass
class LinkStates:
    """Per environment and collider body: body-frame pose and COM velocity, world frame (N, B, ...)."""
    pos: np.ndarray  # (N, B, 3) body frame origin
    quat: np.ndarray  # (N, B, 4) wxyz
    com_vel: np.ndarray  # (N, B, 3)
    ang_vel: np.ndarray  # (N, B, 3)


@runtime_checkable
class SoilBackend(Protocol):
    """What the coupling needs from a soil: one 5 ms material step from the links' states, and
    per-world reset, move, digests and read-back (implemented by MPMSoil and SurrogateSoil)."""
    name: str
    n_envs: int
    body_names: list[str]

    def step(self, links, collider_mass: np.ndarray | None = None) -> np.ndarray:
        """One 5 ms material step from link states (LinkStates): wrenches (N, B, 6),
        world-frame force and torque about each link's COM, to apply during the next host tick."""

    def contact_force(self) -> np.ndarray:
        """Material force magnitude per environment and link (N, B) of the last step."""

    def reset(self, env_ids) -> None:
        """Rebuild only these environments' material (others untouched) and clear their wrenches."""

    def world_digest(self, env: int) -> str:
        """Hash of one environment's material state (selective-reset checks)."""

    def world_digests(self, envs) -> list[str]:
        """world_digest of each listed environment (one read-back where the engine needs one)."""

    def retile(self, i: int, spec: "WorldSpec") -> None:
        """Move world i to another tile (a reset of it follows); the other worlds untouched."""

    def describe(self) -> dict:
        """Every effective parameter, defaults included, read back from the engine where there is one."""

    def surface_window(self, i: int, lo_xy: np.ndarray, n: int, cell: float) -> np.ndarray:
        """World ``i``'s material surface height (m, world z) on an ``n`` x ``n`` grid of ``cell``-sized
        squares whose lower corner is ``lo_xy`` (world frame): the lowest surface in each square (so a
        footprint shows), NaN where there is no material. Read-only: videos and the viewer draw it."""
