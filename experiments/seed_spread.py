"""Policies compared over several evaluation seeds: per family the failures summed over the seeds,
the root and planar-velocity RMSE pooled through squared errors, and per seed the paired difference
from a baseline policy (how often a candidate beats it in failures and in each RMSE).

    python experiments/seed_spread.py DIR --baseline teacher --out spread.json

DIR holds one folder per policy, each with one `softtrack evaluate` run directory per seed
(DIR/POLICY/sSEED/evaluation.json).

Journal entries:
    docs/journal/2026-12-16-learning-over-ten-seeds.md
    docs/journal/2026-12-18-twins-restart-together-and-reward-of-a-fall.md
    docs/journal/2026-12-19-lambda-1-gain-does-not-repeat.md
(an experiment script, kept with the entries that use it: run it from the repository root)
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from softtrack.provenance import write_json

SOIL = ("sand", "mud", "mixed_rocks")


def load(root: Path) -> dict:
    runs = {}
    for pol in sorted(p for p in root.iterdir() if p.is_dir()):
        for run in sorted(pol.glob("s*/evaluation.json")):
            runs.setdefault(pol.name, {})[int(run.parent.name[1:])] = json.loads(run.read_text())["families"]
    return runs


def pooled(evals: list[dict], family: str) -> dict:
    steps = sum(e[family]["control_steps"] for e in evals)
    sq_root = sum(e[family]["root_rmse_m"] ** 2 * e[family]["control_steps"] for e in evals)
    sq_vel = sum(e[family]["planar_velocity_rmse_mps"] ** 2 * e[family]["control_steps"] for e in evals)
    return {"failures": sum(e[family]["task_failures"] for e in evals),
            "full_references": sum(e[family]["full_references"] for e in evals),
            "root_rmse_m": round(math.sqrt(sq_root / steps), 4), "planar_velocity_rmse_mps": round(math.sqrt(sq_vel / steps), 4),
            "robot_seconds": round(sum(e[family]["robot_seconds"] for e in evals), 3)}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path, help="DIR/POLICY/sSEED/evaluation.json")
    ap.add_argument("--baseline", default="teacher", help="the policy folder the others are paired with")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    runs = load(a.root)
    if a.baseline not in runs:
        raise SystemExit(f"no baseline folder {a.baseline!r} under {a.root}")
    base = runs[a.baseline]
    out = {"baseline": a.baseline, "policies": {}}
    for pol, by_seed in runs.items():
        seeds = sorted(s for s in by_seed if s in base)
        fams = list(by_seed[seeds[0]])
        row = {"seeds": seeds, "families": {f: pooled([by_seed[s] for s in seeds], f) for f in fams}}
        row["soil_failures"] = sum(row["families"][f]["failures"] for f in SOIL if f in fams)
        per_seed = []
        for s in seeds:
            c, b = by_seed[s], base[s]
            fail_c = sum(c[f]["task_failures"] for f in SOIL)
            fail_b = sum(b[f]["task_failures"] for f in SOIL)
            rmse_ok = all(c[f][k] <= b[f][k] for f in SOIL for k in ("root_rmse_m", "planar_velocity_rmse_mps"))
            per_seed.append({"seed": s, "soil_failures": [fail_b, fail_c], "gate1": fail_c <= 0.8 * fail_b,
                             "gate2": c["ground"]["task_failures"] == 0, "gate3": rmse_ok})
        row["per_seed"] = per_seed
        row["seeds_passing"] = {g: sum(p[g] for p in per_seed) for g in ("gate1", "gate2", "gate3")}
        out["policies"][pol] = row
        fam = "  ".join(f"{f} {v['failures']}/{v['root_rmse_m']:.3f}/{v['planar_velocity_rmse_mps']:.3f}"
                        for f, v in row["families"].items())
        print(f"{pol:28s} soil failures {row['soil_failures']:3d} over {len(seeds)} seeds; {fam}; "
              f"seeds passing gate 1/2/3: {row['seeds_passing']}")
    write_json(a.out, out)
    return out


if __name__ == "__main__":
    main()
