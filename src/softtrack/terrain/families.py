"""Terrain families and the fifteen ground/sand/mud/rock combinations (report section 4.1).

A combination is a non-empty subset of {ground, sand, mud, rock}: 2^4 - 1 = 15. Its patch is
made of adjacent strips of the listed surface materials (ground = a rigid strip at z = 0,
sand, mud) in that order along x, plus rock boxes when ``rock`` is listed; a combination
without a surface material ({rock}) has rocks on a rigid patch. Level labels: 0 ground;
1 one soil (optionally beside rigid ground); 2 soil pairs and rock combinations with at
most two of sand/mud/rock; 3 sand, mud and rocks together.
"""

from __future__ import annotations

from itertools import combinations
from typing import Literal

from softtrack.errors import InputError

ELEMENTS = ("ground", "sand", "mud", "rock")
SURFACES = ("ground", "sand", "mud")
SOILS = ("sand", "mud")

TRAINING_FAMILIES = ("ground", "sand", "mud", "sand_mud")
EVALUATION_FAMILIES = ("ground", "sand", "mud", "mixed_rocks")  # mixed = sand + mud strips + rocks
FAMILIES = tuple(dict.fromkeys(TRAINING_FAMILIES + EVALUATION_FAMILIES))
Family = Literal["ground", "sand", "mud", "sand_mud", "mixed_rocks"]
"""A terrain family name, as the command line offers it (FAMILIES, checked equal in tests/test_cli_help.py)."""
FAMILY_COMBINATION = {
    "ground": frozenset({"ground"}),
    "sand": frozenset({"sand"}),
    "mud": frozenset({"mud"}),
    "sand_mud": frozenset({"sand", "mud"}),
    "mixed_rocks": frozenset({"sand", "mud", "rock"}),
}


class UnknownFamilyError(InputError):
    pass


def all_combinations() -> tuple[frozenset, ...]:
    out = []
    for k in range(1, len(ELEMENTS) + 1):
        out.extend(frozenset(c) for c in combinations(ELEMENTS, k))
    return tuple(out)


def combination_level(combo: frozenset) -> int:
    others = combo & {"sand", "mud", "rock"}
    if not others:
        return 0
    if len(others) == 3:
        return 3
    if len(others) == 1 and others <= set(SOILS):
        return 1
    return 2


def combination_name(combo: frozenset) -> str:
    for fam, c in FAMILY_COMBINATION.items():
        if c == combo:
            return fam
    return "+".join(e for e in ELEMENTS if e in combo)


def surface_strips(combo: frozenset) -> tuple[str, ...]:
    strips = tuple(e for e in SURFACES if e in combo)
    return strips or ("ground",)


def check_families(families) -> tuple[str, ...]:
    fams = tuple(families)
    if not fams:
        raise UnknownFamilyError("no terrain family given; choose from " + ", ".join(FAMILIES))
    bad = [f for f in fams if f not in FAMILIES]
    if bad:
        raise UnknownFamilyError(f"unknown terrain family {bad[0]!r}; choose from {', '.join(FAMILIES)}")
    if len(set(fams)) != len(fams):
        raise UnknownFamilyError(f"terrain family listed twice in {list(fams)}")
    return fams
