"""Sand and mud presets (report section 4.2) as Newton implicit-MPM per-particle attributes.

Explicit values are the report's; every other parameter is Newton's default and is read
back from the solver's arrays after building, marked as such. These are illustrative
constitutive choices, not measured real-soil calibration (the report says so too).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from softtrack.errors import InputError

# Newton implicit-MPM per-particle parameters (names of the `mpm:` custom attributes)
PARAMETERS = ("young_modulus", "poisson_ratio", "damping", "friction", "yield_pressure", "tensile_yield_ratio",
              "yield_stress", "hardening", "hardening_rate", "softening_rate", "dilatancy", "viscosity")


class UnknownMaterialError(InputError):
    pass


@dataclass(frozen=True)
class Material:
    name: str
    density: float  # kg/m^3; Newton has no density attribute: particle mass = density * cell volume
    explicit: dict = field(default_factory=dict)  # parameter -> value set by us

    def attributes(self, n: int) -> dict[str, list[float]]:
        return {f"mpm:{k}": [float(v)] * n for k, v in self.explicit.items()}


SAND = Material("sand", 1600.0, {"friction": 0.75})
# yield pressure 1e10 and tensile-yield ratio 1 are explicit for mud (report section 4.2)
MUD = Material("mud", 1500.0, {"friction": 0.0, "viscosity": 100.0, "yield_stress": 300.0,
                               "yield_pressure": 1.0e10, "tensile_yield_ratio": 1.0})
MATERIALS = {"sand": SAND, "mud": MUD}


def material(name: str) -> Material:
    try:
        return MATERIALS[name]
    except KeyError as e:
        raise UnknownMaterialError(f"unknown material {name!r}; choose from {', '.join(MATERIALS)}") from e


def read_back(model, ranges: dict[str, list[tuple[int, int]]]) -> dict:
    """Every parameter of every material as the solver's model holds it, marked explicit or default.

    ``ranges`` maps material name -> particle index ranges [start, end) that use it.
    """
    out = {}
    for name, spans in ranges.items():
        if not spans:
            continue
        idx = np.concatenate([np.arange(a, b) for a, b in spans])
        mat = material(name)
        entry = {}
        for p in PARAMETERS:
            arr = getattr(model.mpm, p).numpy()[idx]
            vals = np.unique(arr)
            entry[p] = {"value": float(vals[0]) if len(vals) == 1 else vals.tolist(),
                        "source": "explicit" if p in mat.explicit else "newton default"}
        masses = model.particle_mass.numpy()[idx]
        radii = model.particle_radius.numpy()[idx]
        entry["density"] = {"value": float(np.mean(masses / (2 * radii) ** 3)), "source": "explicit",
                            "note": "particle mass / (2 r)^3, Newton's volume convention"}
        entry["particles"] = int(len(idx))
        out[name] = entry
    return out
