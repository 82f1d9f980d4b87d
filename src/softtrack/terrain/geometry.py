"""Tile and patch geometry, bed depth and the MPM particle layout (report sections 4.1, 4.2).

Local tile frame: walkable XY [-2, -2] to [8, 8] m; material patch x 0.20-2.40,
y -0.70-1.70 m; rigid aprons at z = 0; material top z = 0, original bottom -0.14 m, box
bottom -0.20 m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from softtrack.errors import InputError

TILE_PITCH_M = 10.5
TILE_GRID = 16
WALKABLE_LO = (-2.0, -2.0)
WALKABLE_HI = (8.0, 8.0)
PATCH_X = (0.20, 2.40)
PATCH_Y = (-0.70, 1.70)
TOP_Z = 0.0
ORIGINAL_BOTTOM_Z = -0.14
BOX_BOTTOM_Z = -0.20
DEPTH_RANGE_M = (0.02, 0.14)


class DepthError(InputError):
    pass


def map_span_m() -> float:
    """16 tiles on a 10.5 m pitch, each 10 m walkable: 15 * 10.5 + 10 = 167.5 m."""
    return (TILE_GRID - 1) * TILE_PITCH_M + (WALKABLE_HI[0] - WALKABLE_LO[0])


@dataclass(frozen=True)
class Bed:
    """Depth helper: the rigid bed raised to -depth, particles clipped to [-depth, 0]."""
    depth_m: float
    top_z: float
    bottom_z: float  # rigid bed floor under the material
    box_bottom_z: float


def bed_for_depth(depth_m: float, water: bool = False, layers=None) -> Bed:
    """Raise the rigid bed and clip the particle bounds; the top stays at zero (section 4.2)."""
    if water:
        raise DepthError("the dry-depth helper refuses water cases: water is not a modelled phase")
    if layers:
        raise DepthError("the dry-depth helper refuses layered beds: one material per strip only")
    lo, hi = DEPTH_RANGE_M
    if not (isinstance(depth_m, (int, float)) and math.isfinite(depth_m) and lo - 1e-12 <= depth_m <= hi + 1e-12):
        raise DepthError(f"bed depth {depth_m!r} m is outside [{lo}, {hi}] m")
    return Bed(depth_m=float(depth_m), top_z=TOP_Z, bottom_z=TOP_Z - float(depth_m), box_bottom_z=BOX_BOTTOM_Z)


@dataclass(frozen=True)
class Rock:
    """A fixed box proxy: centre (x, y), horizontal half-sizes, top; base at -0.14 m."""
    cx: float
    cy: float
    hx: float
    hy: float
    top: float
    base: float = ORIGINAL_BOTTOM_Z

    def contains_xy(self, pts: np.ndarray) -> np.ndarray:
        return (np.abs(pts[..., 0] - self.cx) <= self.hx) & (np.abs(pts[..., 1] - self.cy) <= self.hy)


@dataclass(frozen=True)
class Strip:
    material: str  # ground | sand | mud
    x0: float
    x1: float


STRIP_BOUNDARY_SHIFT_M = 0.005
"""Default strip boundaries sit this far past the equal-width positions: off the h/2 particle grid
of the report's h = 2 cm voxel (half a particle spacing), which reproduces its recorded sand+mud
counts (795,600 / 318,240 / 106,080 at 14 / 6 / 2 cm: 221 particle columns, one more than a
single soil's 220). The report does not give its boundary; an on-grid boundary (x = 1.30 m) gives
220 columns, which ``boundaries=(0.5,)`` still selects."""


def strips_for(materials: tuple[str, ...], boundaries: tuple[float, ...] | None = None) -> tuple[Strip, ...]:
    """Adjacent strips along x, in the order given: equal widths with each boundary shifted by
    STRIP_BOUNDARY_SHIFT_M, unless boundary fractions are given."""
    x0, x1 = PATCH_X
    n = len(materials)
    shift = STRIP_BOUNDARY_SHIFT_M / (x1 - x0)
    fr = boundaries if boundaries is not None else tuple(k / n + shift for k in range(1, n))
    if len(fr) != n - 1 or any(not 0 < f < 1 for f in fr) or list(fr) != sorted(fr):
        raise ValueError(f"strip boundaries {fr} must be {n - 1} increasing fractions in (0, 1)")
    edges = [x0] + [x0 + (x1 - x0) * f for f in fr] + [x1]
    return tuple(Strip(m, edges[k], edges[k + 1]) for k, m in enumerate(materials))


def axis_count(extent: float, voxel: float, per_voxel: int = 2) -> int:
    """Particles per axis: ceil(extent / (h/per_voxel)), floating point as is (0.14 m at h/2 = 0.01 gives 15)."""
    return math.ceil(extent / (voxel / per_voxel))


@dataclass(frozen=True)
class StripParticles:
    """The particle grid of one material strip at a voxel: counts, spacing, bounds, particles left out in rocks."""
    material: str
    per_axis: tuple[int, int, int]
    spacing: tuple[float, float, float]
    bounds: tuple[tuple[float, float], tuple[float, float], tuple[float, float]]
    omitted_in_rocks: int

    @property
    def grid_count(self) -> int:
        return self.per_axis[0] * self.per_axis[1] * self.per_axis[2]

    @property
    def count(self) -> int:
        return self.grid_count - self.omitted_in_rocks

    @property
    def radius(self) -> float:
        """cbrt(dx dy dz) / 2, Newton's (2r)^3 volume convention."""
        return float(np.cbrt(self.spacing[0] * self.spacing[1] * self.spacing[2]) / 2)

    def positions(self) -> np.ndarray:
        """Cell-centred regular grid (no jitter), local frame, before rock removal."""
        axes = [lo + (np.arange(n) + 0.5) * d for (lo, _), n, d in zip(self.bounds, self.per_axis, self.spacing)]
        g = np.meshgrid(*axes, indexing="ij")
        return np.stack([a.ravel() for a in g], axis=1)


def particle_layout(strips: tuple[Strip, ...], rocks: tuple[Rock, ...], bed: Bed, voxel: float,
                    patch_y: tuple[float, float] = PATCH_Y, per_voxel: int = 2) -> list[StripParticles]:
    """Per soil strip: counts per axis, spacing = extent / count (target h/per_voxel; the report's h/2),
    particles inside rocks omitted."""
    if not (voxel > 0 and math.isfinite(voxel)):
        raise ValueError(f"voxel size must be positive, got {voxel}")
    out = []
    y0, y1 = patch_y
    z0, z1 = bed.bottom_z, bed.top_z
    for s in strips:
        if s.material == "ground":
            continue
        bounds = ((s.x0, s.x1), (y0, y1), (z0, z1))
        per_axis = tuple(axis_count(hi - lo, voxel, per_voxel) for lo, hi in bounds)
        spacing = tuple((hi - lo) / n for (lo, hi), n in zip(bounds, per_axis))
        sp = StripParticles(s.material, per_axis, spacing, bounds, 0)
        omitted = 0
        if rocks:
            pts = sp.positions()[:, :2]
            inside = np.zeros(len(pts), bool)
            for r in rocks:
                inside |= r.contains_xy(pts)
            # per column: every layer of a covered column is inside the rock (bases at -0.14)
            omitted = int(inside.sum())
        out.append(StripParticles(s.material, per_axis, spacing, bounds, omitted))
    return out
