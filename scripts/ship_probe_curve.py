"""Turn a finished force-depth probe run directory into a reference-curve file shipped in the package
(src/softtrack/data/fidelity/), so that a refit, a test or a reviewer never needs hours of MPM.

    python scripts/ship_probe_curve.py RUN_DIR NAME
    python scripts/ship_probe_curve.py --case runs/fidelity/cases/KEY.json --revision REV NAME

The second form ships one case of a `softtrack fidelity` study (REV: the code revision that computed it;
the study's queue log records it), with a `softtrack fidelity` command that computes it.

The file holds the curves, the effective settings (the voxel the run used, whatever the older
config layout said), the command, the code revision, the wall time and the SHA-256 of the settings.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from softtrack.hashing import sha256_json
from softtrack.probes.force_depth import ForceDepthConfig, case_settings
from softtrack.probes.guided import ProbeBed
from softtrack.provenance import write_json
from softtrack.soil.mpm import MPMConfig


def probe_config(config: dict, voxel: float) -> ForceDepthConfig:
    """The run's ForceDepthConfig from its config.json; runs recorded before the one-SoilConfig redesign
    kept the effective voxel beside the MPM settings, so the voxel the case used is passed in."""
    mpm_fields = MPMConfig.__dataclass_fields__
    mpm = MPMConfig(**{**{k: v for k, v in config["mpm"].items() if k in mpm_fields}, "voxel": voxel})
    bed = config.get("bed", {"x": ProbeBed().x, "y": ProbeBed().y})
    keep = ("speeds_mps", "max_depth_fraction", "drag_depths_fraction", "drag_speed_mps", "drag_distance_m", "sole",
            "dt", "hold_load_n", "hold_s")
    return ForceDepthConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in config.items() if k in keep},
                            mpm=mpm, bed=ProbeBed(x=tuple(bed["x"]), y=tuple(bed["y"])))


def fidelity_command(s: dict) -> str:
    """A `softtrack fidelity` command whose grid contains the case with these settings."""
    mpm = s["mpm"]
    parts = ["softtrack fidelity", f"--materials {s['material']}", f"--depths {s['bed_depth_m']}", f"--soles {s['sole']}",
             f"--voxels {s['voxel_m']}", f"--iterations {mpm['max_iterations']}"]
    if mpm.get("particles_per_voxel", 2) != 2:
        parts.append(f"--particles-per-voxel {mpm['particles_per_voxel']}")
    parts.append(f"--speeds-mps {s['speeds_mps'][0] if s['speeds_mps'] else 0.05}")
    if not s["drag_depths_fraction"] and s["speeds_mps"]:
        parts.append("--no-drag")
    if mpm.get("collider_margin_m", 0.0):
        parts.append(f"--collider-margin-voxels {mpm['collider_margin_m'] / s['voxel_m']:g}")
    if s.get("settle_s", 0.0) > 0:
        parts.append(f"--settle-s {s['settle_s']}")
    if "hold_load_n" in s:
        parts.append(f"--hold-load-n {s['hold_load_n']}")
    if s["bed_m"] != {"x": list(ProbeBed().x), "y": list(ProbeBed().y)}:
        parts.append(f"--bed.x {s['bed_m']['x'][0]} {s['bed_m']['x'][1]} --bed.y {s['bed_m']['y'][0]} {s['bed_m']['y'][1]}")
    return " ".join(parts + ["--out runs/fidelity"])


def ship_case(path: Path, revision: str) -> dict:
    doc = json.loads(path.read_text())
    if sha256_json(doc["settings"]) != doc["settings_sha256"]:
        raise SystemExit(f"{path}: its settings do not hash to its key")
    receipt = path.parent.parent / "receipt.json"
    versions = json.loads(receipt.read_text()).get("versions", {}) if receipt.is_file() else {}
    return {**doc, "command": fidelity_command(doc["settings"]), "code_revision": {"revision": revision, "dirty": False},
            "versions": {k: versions.get(k) for k in ("newton", "warp-lang", "mujoco", "python")},
            "machine": "2-core CPU, Warp on one thread",
            "date": time.strftime("%Y-%m-%d", time.gmtime(path.stat().st_mtime))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path, nargs="?", help="a finished `softtrack probe force-depth` run directory")
    ap.add_argument("name", help="file stem under src/softtrack/data/fidelity/")
    ap.add_argument("--case", type=Path, help="a case file of a `softtrack fidelity` study instead of a run directory")
    ap.add_argument("--revision", help="with --case: the code revision that computed it")
    a = ap.parse_args()
    out = Path(__file__).resolve().parents[1] / "src" / "softtrack" / "data" / "fidelity" / f"{a.name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    if a.case is not None:
        if not a.revision:
            raise SystemExit("--case needs --revision (the code revision that computed the case)")
        doc = ship_case(a.case, a.revision)
        write_json(out, doc)
        print(f"wrote {out} (settings {doc['settings_sha256'][:12]})")
        return
    receipt = json.loads((a.run_dir / "receipt.json").read_text())
    if receipt.get("exit_status") != "ok":
        raise SystemExit(f"{a.run_dir}: the run did not finish (exit_status {receipt.get('exit_status')!r})")
    config = json.loads((a.run_dir / "config.json").read_text())
    result = json.loads((a.run_dir / "force_depth.json").read_text())
    (case,) = result["cases"]
    settings = case_settings(probe_config(config, case["voxel_m"]), case["material"], case["depth_m"])
    doc = {"settings": settings, "settings_sha256": sha256_json(settings),
           "command": " ".join(["softtrack", *receipt["argv"][1:]]), "code_revision": receipt["git"],
           "versions": {k: receipt["versions"].get(k) for k in ("newton", "warp-lang", "mujoco", "python")},
           "wall_time_s": receipt["wall_time_s"], "machine": "2-core CPU, Warp on one thread",
           "date": time.strftime("%Y-%m-%d", time.gmtime(receipt["started_unix"])),
           "vertical": case["vertical"], "drag": case["drag"]}
    write_json(out, doc)
    print(f"wrote {out} (settings {doc['settings_sha256'][:12]})")


if __name__ == "__main__":
    main()
