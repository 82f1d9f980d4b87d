"""Print the README's soil-fidelity tables (Markdown) from a study's fidelity.json or the shipped summary.

    python scripts/fidelity_table.py [runs/fidelity/fidelity.json]   # default: src/softtrack/data/fidelity_study.json
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

QUANTITIES = (("force_2cm_n", "F 2 cm", "N"), ("force_4cm_n", "F 4 cm", "N"), ("force_6cm_n", "F 6 cm", "N"),
              ("drag_residual_n", "drag residual", "N"), ("static_sinkage_m", "static sinkage", "cm"))


def fmt(q: str, v) -> str:
    if v is None:
        return "–"
    return f"{v * 100:.2f}" if q == "static_sinkage_m" else f"{v:,.0f}"


def main() -> None:
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else (
        Path(__file__).resolve().parents[1] / "src" / "softtrack" / "data" / "fidelity_study.json")
    doc = json.loads(path.read_text())
    default_bed = {"x": [-0.21, 0.29], "y": [-0.2, 0.2]}
    print("| series | quantity | " + " | ".join(["8 cm", "4 cm", "2 cm", "1 cm"]) +
          " | change, two finest | Richardson limit (order) |")
    print("|---|---|---|---|---|---|---|---|")
    for s in doc["series"]:
        if s["bed_m"] != default_bed:
            continue
        name = f"{s['material']} {s['bed_depth_m'] * 100:.0f} cm, {s['sole']}, {s['max_iterations']} it" + (
            "" if s["particles_per_voxel"] == 2 else f", h/{s['particles_per_voxel']}") + (
            f", settled {s['settle_s']:g} s" if s.get("settle_s") else "") + (
            f", collider margin {s['collider_margin_voxels']:g} voxel" if s.get("collider_margin_voxels") else "")
        by_voxel = {round(p["voxel_m"], 4): p for p in s["voxels"]}
        for q, label, unit in QUANTITIES:
            vals = [fmt(q, by_voxel.get(h, {}).get(q)) for h in (0.08, 0.04, 0.02, 0.01)]
            if all(v == "–" for v in vals):
                continue
            f = s["finest_pair"].get(q)
            ch = "–" if not f or f["relative_change"] is None else (
                f"{f['relative_change'] * 100:+.0f} % ({f['voxels_m'][0] * 100:g}→{f['voxels_m'][1] * 100:g} cm)"
                + ("" if f["converged"] else " **not converged**"))
            r = (f or {}).get("richardson") or {}
            rich = "–" if not r else (f"{fmt(q, r['extrapolated'])} ({r['observed_order']:.1f})"
                                      if r.get("extrapolated") is not None else "n/a: " + r["reason"].split(":")[-1].strip())
            print(f"| {name} | {label} ({unit}) | " + " | ".join(vals) + f" | {ch} | {rich} |")


if __name__ == "__main__":
    main()
