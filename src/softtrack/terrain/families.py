"""Terrain family names (report section 4.1)."""

from __future__ import annotations

TRAINING_FAMILIES = ("ground", "sand", "mud", "sand_mud")
EVALUATION_FAMILIES = ("ground", "sand", "mud", "mixed_rocks")  # mixed = sand + mud strips + rocks
FAMILIES = tuple(dict.fromkeys(TRAINING_FAMILIES + EVALUATION_FAMILIES))


class UnknownFamilyError(ValueError):
    pass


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
