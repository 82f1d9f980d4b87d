"""Ship a `softtrack fidelity` study into the package: its fine-voxel cases as reference curves
(src/softtrack/data/fidelity/) and its summary (every case's table row and every series, no curves)
as src/softtrack/data/fidelity_study.json, so that a refit, a test or a reviewer never needs hours of MPM.

    python scripts/ship_fidelity_study.py runs/fidelity --revision REV [--max-voxel 0.01]

REV is the code revision that computed the cases (the study's queue log records it). A case already
shipped under its settings hash is left as it is.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from ship_probe_curve import ship_case  # noqa: E402
from softtrack.probes.reference_curves import shipped_by_hash  # noqa: E402
from softtrack.provenance import write_json  # noqa: E402


def case_name(s: dict) -> str:
    """A file stem naming every setting that differs from the default case (bed, drag, hold, solver)."""
    from softtrack.hashing import sha256_json
    from softtrack.probes.guided import ProbeBed

    kind = f"hold{s['hold_load_n']:g}N{s['hold_s']:g}s" if not s["speeds_mps"] else (
        "" if s["speeds_mps"][0] == 0.05 else f"v{s['speeds_mps'][0]:g}")
    if s["speeds_mps"] and not s["drag_depths_fraction"]:
        kind = f"{kind}_nodrag" if kind else "nodrag"
    if s["bed_m"] != {"x": list(ProbeBed().x), "y": list(ProbeBed().y)}:
        kind += f"_bed{sha256_json(s['bed_m'])[:6]}"
    extra = [k for k in (kind, "" if s["mpm"]["max_iterations"] == 50 else f"it{s['mpm']['max_iterations']}",
                         "" if s["mpm"].get("particles_per_voxel", 2) == 2 else f"h{s['mpm']['particles_per_voxel']}",
                         f"settled{s['settle_s']:g}s" if s.get("settle_s") else "",
                         f"margin{s['mpm']['collider_margin_m'] * 1000:g}mm" if s["mpm"].get("collider_margin_m") else "")
             if k]
    return "_".join([f"force_depth_{s['material']}_{s['bed_depth_m'] * 100:.0f}cm_{s['sole']}_voxel{s['voxel_m']}",
                     *extra])


def merged(old: dict, new: dict) -> dict:
    """The shipped summary plus a partial study: cases by settings hash (the new study's winning) and the
    series computed again from all of them (so a new voxel joins the series it belongs to); each earlier
    revision and note kept."""
    from softtrack.probes.fidelity import series

    have = {c["settings_sha256"] for c in new["cases"]}
    out = dict(new)
    out["cases"] = [c for c in old["cases"] if c["settings_sha256"] not in have] + new["cases"]
    out["series"] = series(out["cases"])
    out["band"] = new.get("band") or old.get("band")
    out["earlier"] = old.get("earlier", []) + [{"code_revision": old.get("code_revision"), "note": old.get("note")}]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", type=Path, help="a `softtrack fidelity` --out folder")
    ap.add_argument("--revision", required=True, help="the code revision that computed its cases")
    ap.add_argument("--max-voxel", type=float, default=0.01, help="ship the cases at this voxel or finer (m)")
    ap.add_argument("--note", default="", help="a line on where the study's cases were computed (kept in the summary)")
    ap.add_argument("--merge", action="store_true",
                    help="add this study's cases and series to the shipped summary instead of replacing it "
                         "(for a study folder that holds only some of the cases)")
    a = ap.parse_args()
    data = HERE.parent / "src" / "softtrack" / "data"
    have = shipped_by_hash()
    for path in sorted((a.study / "cases").glob("*.json")):
        doc = json.loads(path.read_text())
        s = doc["settings"]
        if s["voxel_m"] > a.max_voxel or doc["settings_sha256"] in have:
            continue
        name = case_name(s)
        target = data / "fidelity" / f"{name}.json"
        if target.is_file() and json.loads(target.read_text())["settings_sha256"] != doc["settings_sha256"]:
            raise SystemExit(f"{target} exists with other settings; not overwritten ({path})")
        write_json(target, ship_case(path, a.revision))
        print(f"shipped {name}")
    result = json.loads((a.study / "fidelity.json").read_text())
    summary = {k: result[k] for k in ("cases", "series", "table_depths_m", "reference_speed_mps", "converged_below",
                                      "reference_settings") if k in result}
    summary["band"] = result.get("band")
    summary["code_revision"] = a.revision
    summary["note"] = a.note
    if a.merge and (data / "fidelity_study.json").is_file():
        summary = merged(json.loads((data / "fidelity_study.json").read_text()), summary)
    write_json(data / "fidelity_study.json", summary)
    print(f"wrote {data / 'fidelity_study.json'} ({len(summary['cases'])} cases)")


if __name__ == "__main__":
    main()
