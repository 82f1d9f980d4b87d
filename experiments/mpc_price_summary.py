"""Summarise the MPC's price, part by part (docs/journal/2026-12-22-mpc-price.md), into one JSON file and a table.

    .venv/bin/python experiments/mpc_price_summary.py RUNS_DIR OUT.json

RUNS_DIR holds `softtrack evaluate` run directories (any names). Per run: its world (surrogate preset), families,
policy and every MPC option that differs from the defaults, per family the failures, root and planar-velocity RMSE,
full references with contact, and, where a teacher run in the same world, families and seed has the episode-age
bins, the run's RMSE at the teacher's episode ages (softtrack.eval.metrics.age_matched_rmse); with its argv, code
revision and wall time from receipt.json.
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict
from pathlib import Path

from softtrack.eval.metrics import age_matched_rmse
from softtrack.planner.config import MPCConfig, PlannerConfig


def _diff(have: dict, default: dict, prefix: str = "") -> dict:
    return {prefix + k: v for k, v in have.items() if default.get(k) != (tuple(v) if isinstance(v, list) else v)}


def describe(cfg: dict) -> str:
    """The policy and every MPC or planner option of the run that is not the default."""
    pol = cfg["policy"]
    diff = _diff(cfg.get("planner") or {}, asdict(PlannerConfig()), "planner.") if pol in ("mpc", "planner") else {}
    if pol == "mpc":
        diff |= _diff(cfg["mpc"], asdict(MPCConfig()))
    name = {"planner": "oracle planner (model = world, exact state)", "mpc": "MPC"}.get(pol, pol)
    if pol not in ("mpc", "planner"):
        return name
    return name + (" (" + ", ".join(f"{k}={' '.join(v) if isinstance(v, list) else v}" for k, v in
                                    sorted(diff.items())) + ")" if diff else " (defaults)")


def load(d: Path) -> dict | None:
    if not (d / "evaluation.json").exists():
        return None
    ev = json.loads((d / "evaluation.json").read_text())
    cfg = json.loads((d / "config.json").read_text())
    rc = json.loads((d / "receipt.json").read_text())
    same = (cfg["soil"]["surrogate"]["preset"], tuple(cfg["families"]), cfg["seed"], cfg["duration"],
            json.dumps(cfg["clips"], sort_keys=True), cfg["obs_noise"])
    return {"name": d.name, "world": cfg["soil"]["surrogate"]["preset"], "families": cfg["families"],
            "seed": cfg["seed"], "policy": cfg["policy"], "what": describe(cfg), "ev": ev, "same": same,
            "argv": rc.get("argv"), "revision": rc.get("git"), "wall_time_s": rc.get("wall_time_s")}


def main(argv=None) -> None:
    args = argv or sys.argv[1:]
    runs, out = Path(args[0]), Path(args[1])
    rows = [r for d in sorted(runs.iterdir()) if d.is_dir() and (r := load(d))]
    teachers = {}
    for r in rows:  # the teacher of a run: the same world, families, seed, duration, clips and observation noise
        if r["policy"] == "teacher":
            if r["same"] in teachers:
                raise SystemExit(f"two teacher runs of one setting: {teachers[r['same']]['name']} and {r['name']}")
            teachers[r["same"]] = r
    doc = []
    for r in rows:
        t = teachers.get(r["same"])
        fams = {}
        for f in r["families"]:
            s = r["ev"]["families"][f]
            row = {"failures": s["task_failures"], "root_rmse_m": round(s["root_rmse_m"], 4),
                   "planar_velocity_rmse_mps": round(s["planar_velocity_rmse_mps"], 4),
                   "full_references_with_contact": s["full_references_with_contact"],
                   "clip_failures": {k: c["task_failures"] for k, c in s["clips"].items()}}
            if t is not None and "by_episode_age" in s and "by_episode_age" in t["ev"]["families"][f]:
                am = age_matched_rmse(t["ev"]["families"][f], s)
                row["at_teacher_ages"] = {k: round(v, 4) if isinstance(v, float) else v for k, v in am.items()}
            if "by_episode_age" in s:
                row["root_rmse_by_age_m"] = [None if x is None or x != x else round(x, 4)
                                             for x in s["by_episode_age"]["root_rmse_m"]]
                row["age_edges_s"] = s["by_episode_age"]["edges_s"]
            fams[f] = row
        m = r["ev"].get("mpc") or {}
        doc.append({k: r[k] for k in ("name", "world", "families", "seed", "what", "argv", "revision", "wall_time_s")}
                   | {"per_family": fams, "bank_end": m.get("bank"), "estimate": m.get("estimate")})
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps({"runs": doc}, indent=1) + "\n")
    tmp.replace(out)
    for d in doc:
        for f, row in d["per_family"].items():
            am = row.get("at_teacher_ages", {})
            print(f"{d['world']:>22} {f:>5} {d['what'][:70]:<70} {row['failures']:>3} {row['root_rmse_m']:.3f} "
                  f"{row['planar_velocity_rmse_mps']:.3f} at teacher ages {am.get('root_rmse_m') or float('nan'):.3f}"
                  f" / {am.get('baseline_root_rmse_m') or float('nan'):.3f}")


if __name__ == "__main__":
    main()
