"""`softtrack terrain`: describe a family's patch as JSON, or draw the map and one tile per family."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from softtrack.terrain.families import Family, check_families
from softtrack.terrain.geometry import (
    BOX_BOTTOM_Z,
    PATCH_X,
    PATCH_Y,
    WALKABLE_HI,
    WALKABLE_LO,
    bed_for_depth,
    map_span_m,
    particle_layout,
)
from softtrack.terrain.map import TerrainMap


@dataclass(frozen=True)
class TerrainConfig:
    """Describe terrain patches (--json) or draw the map and tiles (--out DIR)."""
    family: Family = "sand"
    """Family whose first tile in the map is described: ground, sand, mud, sand_mud, mixed_rocks."""
    depth: float = 0.14
    """Bed depth in m, within [0.02, 0.14]; the rigid bed is raised, the top stays at 0."""
    voxel: float = 0.02
    """MPM voxel size h in m; particles at target spacing h/2."""
    seed: int = 0
    """Terrain map seed."""
    json: bool = False
    """Print the patch description as JSON."""
    out: Path | None = None
    """Write the map picture and one picture per family into this folder."""


def describe_patch(terrain: TerrainMap, family: str, depth: float, voxel: float) -> dict:
    check_families([family])
    tile = terrain.tiles_of(family)[0]
    bed = bed_for_depth(depth)
    layout = particle_layout(tile.strips, tile.rocks, bed, voxel)
    count = sum(s.count for s in layout)
    return {
        "family": family, "map_seed": terrain.seed, "map_sha256": terrain.digest, "tile": tile.describe(),
        "walkable_bounds_local_m": {"lo": list(WALKABLE_LO), "hi": list(WALKABLE_HI)},
        "patch_bounds_local_m": {"x": list(PATCH_X), "y": list(PATCH_Y), "z": [bed.bottom_z, bed.top_z]},
        "bed": {"depth_m": bed.depth_m, "rigid_bed_z_m": bed.bottom_z, "top_z_m": bed.top_z, "box_bottom_z_m": BOX_BOTTOM_Z},
        "voxel_m": voxel, "target_particle_spacing_m": voxel / 2,
        "strips": [{"material": s.material, "x0": s.x0, "x1": s.x1} for s in tile.strips],
        "rocks": [r.__dict__ for r in tile.rocks],
        "particles_per_axis": {s.material: list(s.per_axis) for s in layout},
        "particle_spacing_m": {s.material: list(s.spacing) for s in layout},
        "particle_radius_m": {s.material: s.radius for s in layout},
        "particles_omitted_in_rocks": sum(s.omitted_in_rocks for s in layout),
        "particle_count": count,
        "map": {"tiles": len(terrain.tiles), "span_m": map_span_m(), "level_tiles": terrain.level_counts()},
    }
