"""Turn a finished force-depth probe run directory into a reference-curve file shipped in the package
(src/softtrack/data/fidelity/), so that a refit, a test or a reviewer never needs hours of MPM.

    python scripts/ship_probe_curve.py RUN_DIR NAME

The file holds the curves, the effective settings (the voxel the run used, whatever the older
config layout said), the command, the code revision, the wall time and the SHA-256 of the settings.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from softtrack.hashing import sha256_json
from softtrack.provenance import write_json


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path, help="a finished `softtrack probe force-depth` run directory")
    ap.add_argument("name", help="file stem under src/softtrack/data/fidelity/")
    a = ap.parse_args()
    receipt = json.loads((a.run_dir / "receipt.json").read_text())
    if receipt.get("exit_status") != "ok":
        raise SystemExit(f"{a.run_dir}: the run did not finish (exit_status {receipt.get('exit_status')!r})")
    config = json.loads((a.run_dir / "config.json").read_text())
    result = json.loads((a.run_dir / "force_depth.json").read_text())
    (case,) = result["cases"]
    mpm = {k: v for k, v in config["mpm"].items() if k not in ("voxel", "device")}
    settings = {"probe": "force-depth", "material": case["material"], "bed_depth_m": case["depth_m"],
                "voxel_m": case["voxel_m"], "sole": case["sole"], "dt_s": config["dt"],
                "speeds_mps": config["speeds_mps"], "max_depth_fraction": config["max_depth_fraction"],
                "drag_depths_fraction": config["drag_depths_fraction"], "drag_speed_mps": config["drag_speed_mps"],
                "drag_distance_m": config["drag_distance_m"], "bed_m": case.get("bed_m", {"x": [-0.21, 0.29],
                                                                                         "y": [-0.2, 0.2]}),
                "mpm": mpm, "device": config["mpm"].get("device", config.get("soil_device", "cpu"))}
    doc = {"settings": settings, "settings_sha256": sha256_json(settings),
           "command": " ".join(["softtrack", *receipt["argv"][1:]]), "code_revision": receipt["git"],
           "versions": {k: receipt["versions"].get(k) for k in ("newton", "warp-lang", "mujoco", "python")},
           "wall_time_s": receipt["wall_time_s"], "machine": "2-core CPU, Warp on one thread",
           "date": time.strftime("%Y-%m-%d", time.gmtime(receipt["started_unix"])),
           "vertical": case["vertical"], "drag": case["drag"]}
    out = Path(__file__).resolve().parents[1] / "src" / "softtrack" / "data" / "fidelity" / f"{a.name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, doc)
    print(f"wrote {out} (settings {doc['settings_sha256'][:12]})")


if __name__ == "__main__":
    main()
