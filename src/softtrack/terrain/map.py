"""The tiled terrain map: 16 x 16 tiles, four levels of 64 tiles, rock proxies (section 4.1).

Rows 0-3 are level 0, rows 4-7 level 1, rows 8-11 level 2, rows 12-15 level 3; within a
level, its combinations share the 64 tiles equally and are shuffled from the seed. Rock
tiles get 2 + level boxes with centres x 0.60-2.15, y -0.45-1.45, half-sizes 0.06-0.14
and tops from 0.025 to 0.04 + 0.025 * level m; bases at -0.14 m.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from softtrack.hashing import sha256_json
from softtrack.terrain.families import (
    FAMILY_COMBINATION,
    all_combinations,
    check_families,
    combination_level,
    combination_name,
    surface_strips,
)
from softtrack.terrain.geometry import TILE_GRID, TILE_PITCH_M, WALKABLE_HI, WALKABLE_LO, Rock, Strip, strips_for

LEVELS = 4
TILES_PER_LEVEL = TILE_GRID * TILE_GRID // LEVELS
ROCK_CX, ROCK_CY = (0.60, 2.15), (-0.45, 1.45)
ROCK_HALF = (0.06, 0.14)
ROCK_TOP_MIN = 0.025


def rock_top_max(level: int) -> float:
    return 0.04 + 0.025 * level


def sample_rocks(rng: np.random.Generator, level: int) -> tuple[Rock, ...]:
    n = 2 + level
    return tuple(Rock(cx=float(rng.uniform(*ROCK_CX)), cy=float(rng.uniform(*ROCK_CY)),
                      hx=float(rng.uniform(*ROCK_HALF)), hy=float(rng.uniform(*ROCK_HALF)),
                      top=float(rng.uniform(ROCK_TOP_MIN, rock_top_max(level)))) for _ in range(n))


@dataclass(frozen=True)
class Tile:
    """One 10.5 m tile of the evaluation map (section 4.1): its family's strips, rocks and level."""
    index: int
    row: int
    col: int
    level: int
    combination: frozenset
    strips: tuple[Strip, ...]
    rocks: tuple[Rock, ...]

    @property
    def name(self) -> str:
        return combination_name(self.combination)

    @property
    def origin(self) -> np.ndarray:
        """World XY of the tile's local origin; walkable bounds are origin + [-2, 8]."""
        return np.array([self.col * TILE_PITCH_M - WALKABLE_LO[0], self.row * TILE_PITCH_M - WALKABLE_LO[1]])

    @property
    def walkable_lo(self) -> np.ndarray:
        return self.origin + np.array(WALKABLE_LO)

    @property
    def walkable_hi(self) -> np.ndarray:
        return self.origin + np.array(WALKABLE_HI)

    def describe(self) -> dict:
        return {"index": self.index, "row": self.row, "col": self.col, "level": self.level,
                "combination": sorted(self.combination), "family": self.name,
                "origin_xy_m": self.origin.tolist(),
                "strips": [s.__dict__ for s in self.strips], "rocks": [r.__dict__ for r in self.rocks]}


@dataclass(frozen=True)
class TerrainMap:
    seed: int
    tiles: tuple[Tile, ...] = field(repr=False)

    @cached_property
    def digest(self) -> str:
        doc = [t.describe() for t in self.tiles]
        return sha256_json(doc)

    def tiles_of(self, family: str) -> list[Tile]:
        check_families([family])
        combo = FAMILY_COMBINATION[family]
        return [t for t in self.tiles if t.combination == combo]

    def level_counts(self) -> dict[int, int]:
        return {lv: sum(t.level == lv for t in self.tiles) for lv in range(LEVELS)}


def build_map(seed: int = 0) -> TerrainMap:
    rng = np.random.default_rng(seed)
    by_level = {lv: [c for c in all_combinations() if combination_level(c) == lv] for lv in range(LEVELS)}
    tiles = []
    for lv in range(LEVELS):
        combos = by_level[lv]
        if TILES_PER_LEVEL % len(combos):
            raise ValueError(f"level {lv}: {len(combos)} combinations do not share {TILES_PER_LEVEL} tiles")
        slots = [c for c in combos for _ in range(TILES_PER_LEVEL // len(combos))]
        order = rng.permutation(len(slots))
        for k in range(TILES_PER_LEVEL):
            combo = slots[order[k]]
            idx = lv * TILES_PER_LEVEL + k
            row, col = divmod(idx, TILE_GRID)
            rocks = sample_rocks(rng, lv) if "rock" in combo else ()
            tiles.append(Tile(idx, row, col, lv, combo, strips_for(surface_strips(combo)), rocks))
    return TerrainMap(seed=seed, tiles=tuple(tiles))
