"""Summarise the planner measurements of issue 33 (docs/journal/2026-12-20-planner.md) into one JSON file.

    .venv/bin/python experiments/planner_summary.py RUNS_DIR docs/data/planner_2026-12-20.json

RUNS_DIR holds `softtrack evaluate` run directories named teacher_sNN / planner_sNN (the four-family
panel per seed) and mud_kK_hH (the K x H table on mud), a walls.txt of `NAME rc=0 wall_s=S` lines and
commands.txt of `NAME: COMMAND` lines. The five gates are the study's own functions
(study.gates.usefulness_gates) with the `cpu` plan's thresholds; pooling over seeds adds failures,
contact and robot time and pools the RMSEs through their squared errors per control step.
"""

from __future__ import annotations

import json
import math
import sys
import tomllib
from importlib import resources
from pathlib import Path

from softtrack.study.gates import pooled_soil_failures, usefulness_gates


def family_rows(ev: dict) -> dict:
    keep = ("task_failures", "failures_by_criterion", "root_rmse_m", "planar_velocity_rmse_mps", "full_references",
            "episodes_ended", "robot_seconds", "control_steps", "soil_contact_s", "full_references_with_contact")
    out = {}
    for f, fam in ev["families"].items():
        row = {k: fam[k] for k in keep if k in fam}
        ages = fam.get("failure_ages_s") or []
        row["mean_time_to_fall_s"] = sum(ages) / len(ages) if ages else None
        row["failures_per_episode"] = fam["task_failures"] / max(fam["episodes_ended"] or 0, 1)
        out[f] = row
    return out


def pool_seeds(evs: list[dict]) -> dict:
    """Families pooled over seeds: counts and times added, RMSEs through squared errors per step."""
    out = {}
    for f in evs[0]["families"]:
        fams = [e["families"][f] for e in evs]
        steps = sum(x["control_steps"] for x in fams)
        row = {k: sum(x[k] for x in fams) for k in ("task_failures", "full_references", "episodes_ended",
                                                   "robot_seconds", "control_steps", "soil_contact_s",
                                                   "full_references_with_contact")}
        for k in ("root_rmse_m", "planar_velocity_rmse_mps"):
            row[k] = math.sqrt(sum(x[k] ** 2 * x["control_steps"] for x in fams) / steps)
        out[f] = row
    return out


def gates(start: dict, cand: dict, g: dict) -> dict:
    res = usefulness_gates(start, cand, g)
    return {"gates": res, "passed": sum(v["pass"] for v in res), "all_pass": all(v["pass"] for v in res),
            "pooled_soil_failures": [pooled_soil_failures(start), pooled_soil_failures(cand)]}


def main(argv=None) -> None:
    runs, out = map(Path, (argv or sys.argv[1:])[:2])
    g = tomllib.loads(resources.files("softtrack").joinpath("data", "plans", "cpu.toml").read_text())["gates"]
    walls = {}
    for line in (runs / "walls.txt").read_text().splitlines():
        name, rc, wall = line.split()
        walls[name] = {"rc": int(rc.split("=")[1]), "wall_s": float(wall.split("=")[1])}
    commands = {}
    if (runs / "commands.txt").exists():
        for line in (runs / "commands.txt").read_text().splitlines():
            name, cmd = line.split(": ", 1)
            commands[name] = cmd
    ev = {d.name: json.loads((d / "evaluation.json").read_text()) for d in sorted(runs.iterdir())
          if (d / "evaluation.json").exists()}
    doc = {"what": "issue 33: the privileged planner (teacher-guided sampling on the simulator) against the teacher",
           "privileged": True, "gate_thresholds": g, "runs": {}, "seeds": {}, "kxh_mud": []}
    for name, e in ev.items():
        doc["runs"][name] = {"command": commands.get(name), **walls.get(name, {}), "seed": e["seed"],
                             "policy": e["policy"].get("policy"), "planner": e["policy"].get("planner"),
                             "planning": e.get("planner"), "families": family_rows(e)}
    seeds = sorted({int(n.split("_s")[1]) for n in ev if n.startswith("planner_s")})
    for s in seeds:
        t, p = ev.get(f"teacher_s{s}"), ev.get(f"planner_s{s}")
        if t and p:
            doc["seeds"][str(s)] = gates(t["families"], p["families"], g)
    pooled = [s for s in seeds if s != 23 and str(s) in doc["seeds"]]
    if pooled:
        t = pool_seeds([ev[f"teacher_s{s}"] for s in pooled])
        p = pool_seeds([ev[f"planner_s{s}"] for s in pooled])
        doc["pooled_seeds"] = {"seeds": pooled, "teacher": t, "planner": p, **gates(t, p, g)}
    for name, e in ev.items():
        if name.startswith("mud_k"):
            fam = e["families"]["mud"]
            pl = e.get("planner") or {}
            steps = fam["control_steps"] / max(len(fam.get("clips", {})) or 3, 1)
            w = walls.get(name, {}).get("wall_s")
            doc["kxh_mud"].append({"run": name, "samples": e["policy"]["planner"]["samples"],
                                   "horizon": e["policy"]["planner"]["horizon"],
                                   "interval": e["policy"]["planner"]["interval"], "mode": e["policy"]["planner"]["mode"],
                                   "model_preset": e["policy"]["planner"].get("model_preset"),
                                   "failures": fam["task_failures"],
                                   "root_rmse_m": fam["root_rmse_m"],
                                   "planar_velocity_rmse_mps": fam["planar_velocity_rmse_mps"],
                                   "wall_s": w, "wall_s_per_control_step": (w / steps) if w else None,
                                   "planning_s_per_planning_step": pl.get("planning_s_per_step")})
    if "mud_teacher" in ev:  # the teacher on the same mud-only panel: the table's reference row
        fam = ev["mud_teacher"]["families"]["mud"]
        doc["kxh_mud_teacher"] = {"run": "mud_teacher", "failures": fam["task_failures"],
                                  "root_rmse_m": fam["root_rmse_m"],
                                  "planar_velocity_rmse_mps": fam["planar_velocity_rmse_mps"],
                                  "wall_s": walls.get("mud_teacher", {}).get("wall_s")}
    if (runs / "bench_planner.json").exists():  # benchmarks/bench_planner.py's result, run after the evaluations
        doc["bench_planner"] = {"command": "OMP_NUM_THREADS=1 python benchmarks/bench_planner.py",
                                **json.loads((runs / "bench_planner.json").read_text())}
    doc["kxh_mud"].sort(key=lambda r: (r["samples"] * r["horizon"], r["samples"]))
    from softtrack.provenance import write_json

    write_json(out, doc)
    print(json.dumps({k: doc[k] for k in ("seeds", "kxh_mud")}, indent=1, default=str)[:4000])


if __name__ == "__main__":
    main()
