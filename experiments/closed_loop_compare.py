"""Closed loop side by side: `softtrack evaluate --record-soil` runs of the same policy, clips and
families on different soils (e.g. MPM and the surrogate), compared per family and foot: failures,
root and planar-velocity RMSE, material force on each foot and its sole's sinkage below the surface
(both over the ticks the foot is in the material), and a figure of both over time.

    python experiments/closed_loop_compare.py mpm=runs/cl-mpm surrogate=runs/cl-sur --out runs/cl-compare

Journal entry: docs/journal/2026-12-16-mpm-closed-loop.md (an experiment script: run from the repository root).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from softtrack.provenance import write_json
from softtrack.soil.coupling import SOIL_CONTACT_THRESHOLD_N

FEET = ("left", "right")


def _pct(x: np.ndarray, p: float) -> float | None:
    return round(float(np.percentile(x, p)), 4) if len(x) else None


def summarize(run: Path) -> dict:
    ev = json.loads((run / "evaluation.json").read_text())
    tr = np.load(run / "soil_trace.npz")
    out = {"soil": ev["soil_backend"], "families": {}}
    dt = float(tr["t"][1] - tr["t"][0]) if len(tr["t"]) > 1 else 0.0
    for col, fam in enumerate(tr["family"]):
        fam = str(fam)
        f = ev["families"][fam]
        row = {"failures": f["task_failures"], "root_rmse_m": round(f["root_rmse_m"], 4),
               "planar_velocity_rmse_mps": round(f["planar_velocity_rmse_mps"], 4),
               "robot_seconds": f["robot_seconds"], "clip": str(tr["clip"][col]), "feet": {}}
        for k, side in enumerate(FEET):
            force = tr["foot_force_n"][:, col, k]
            sink = -tr["sole_z_m"][:, col, k]  # below the surface (z = 0) is positive
            on = force > SOIL_CONTACT_THRESHOLD_N
            row["feet"][side] = {"contact_s": round(float(on.sum() * dt), 3),
                                 "force_median_n": _pct(force[on], 50), "force_p95_n": _pct(force[on], 95),
                                 "sinkage_median_m": _pct(sink[on], 50), "sinkage_p95_m": _pct(sink[on], 95),
                                 "sinkage_max_m": _pct(sink[on], 100)}
        out["families"][fam] = row
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="LABEL=RUN_DIR of `softtrack evaluate --record-soil`")
    ap.add_argument("--out", type=Path, required=True, help="folder for comparison.json and closed_loop.png")
    a = ap.parse_args(argv)
    runs = dict(r.split("=", 1) for r in a.runs)
    res = {label: summarize(Path(d)) for label, d in runs.items()}
    a.out.mkdir(parents=True, exist_ok=True)
    write_json(a.out / "comparison.json", {"runs": runs, "results": res})
    for label, r in res.items():
        for fam, row in r["families"].items():
            feet = "; ".join(f"{s} {v['contact_s']} s in soil, force {v['force_median_n']}/{v['force_p95_n']} N, "
                             f"sinkage {v['sinkage_median_m']}/{v['sinkage_p95_m']} m" for s, v in row["feet"].items())
            print(f"{label:10s} {fam:5s} failures {row['failures']}, root {row['root_rmse_m']} m, "
                  f"{row['robot_seconds']} robot-s; {feet} (median/p95)")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fams = sorted({f for r in res.values() for f in r["families"]})
    fig, axes = plt.subplots(2, len(fams), figsize=(5 * len(fams), 6), squeeze=False, sharex=True)
    for label, d in runs.items():
        tr = np.load(Path(d) / "soil_trace.npz")
        for j, fam in enumerate(fams):
            cols = np.flatnonzero(tr["family"] == fam)
            for col in cols:
                axes[0, j].plot(tr["t"], tr["foot_force_n"][:, col].max(axis=-1), lw=0.8, label=label)
                axes[1, j].plot(tr["t"], -100 * tr["sole_z_m"][:, col].min(axis=-1), lw=0.8, label=label)
            axes[0, j].set_title(f"{fam}: material force, harder-pressed foot")
            axes[0, j].set_ylabel("force (N)")
            axes[1, j].set_title(f"{fam}: deepest sole below the surface")
            axes[1, j].set_ylabel("sinkage (cm, down positive)")
            axes[1, j].set_xlabel("time (s)")
    axes[0, 0].legend()
    fig.tight_layout()
    fig.savefig(a.out / "closed_loop.png", dpi=110)
    return res


if __name__ == "__main__":
    main()
