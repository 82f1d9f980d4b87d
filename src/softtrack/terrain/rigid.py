"""The rigid parts of a tile, shared by the host (MuJoCo contacts) and the material (MPM static colliders).

Aprons at z = 0 surround an open pit over the patch (their inner faces are the pit walls);
the bed floor closes the pit at -depth (raised by the depth helper); rigid ground strips of
a patch sit at z = 0; rock boxes stand from -0.14 m to their tops. Everything extends down
to the box bottom (-0.20 m).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from softtrack.terrain.geometry import BOX_BOTTOM_Z, PATCH_X, PATCH_Y, TOP_Z, WALKABLE_HI, WALKABLE_LO, Bed


@dataclass(frozen=True)
class RigidBox:
    kind: str  # apron | bed | ground_strip | rock
    centre: tuple[float, float, float]
    half: tuple[float, float, float]


def _box(kind, lo, hi) -> RigidBox:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return RigidBox(kind, tuple((lo + hi) / 2), tuple((hi - lo) / 2))


def rigid_boxes(origin_xy, strips, rocks, bed: Bed, patch_x=PATCH_X, patch_y=PATCH_Y,
                outer_lo=WALKABLE_LO, outer_hi=WALKABLE_HI) -> list[RigidBox]:
    """World-frame boxes of a tile whose local frame starts at ``origin_xy``."""
    ox, oy = float(origin_xy[0]), float(origin_xy[1])
    (x0, x1), (y0, y1) = patch_x, patch_y
    (X0, Y0), (X1, Y1) = outer_lo, outer_hi
    z0, z1 = BOX_BOTTOM_Z, TOP_Z
    o = np.array([ox, oy, 0.0])
    out = [
        _box("apron", o + [X0, Y0, z0], o + [x0, Y1, z1]),
        _box("apron", o + [x1, Y0, z0], o + [X1, Y1, z1]),
        _box("apron", o + [x0, Y0, z0], o + [x1, y0, z1]),
        _box("apron", o + [x0, y1, z0], o + [x1, Y1, z1]),
        _box("bed", o + [x0, y0, z0], o + [x1, y1, bed.bottom_z]),
    ]
    for s in strips:
        if s.material == "ground":
            out.append(_box("ground_strip", o + [s.x0, y0, bed.bottom_z], o + [s.x1, y1, z1]))
    for r in rocks:
        out.append(_box("rock", o + [r.cx - r.hx, r.cy - r.hy, r.base], o + [r.cx + r.hx, r.cy + r.hy, r.top]))
    return out
