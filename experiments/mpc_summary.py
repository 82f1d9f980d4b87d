"""Summarise the MPC study (docs/journal/2026-12-22-mpc.md) into one JSON file and print its tables.

    .venv/bin/python experiments/mpc_summary.py runs/mpc docs/data/mpc_2026-12-22.json [WHO]

RUNS_DIR holds the run directories experiments/mpc_runs.py writes (WHO_WORLD_sSEED[_mud]), its walls.txt and
commands.txt. Per world and seed: each policy's families, the five gates against the teacher in the same world
(the study's own functions, the `cpu` plan's thresholds), pooled soil failures; seeds 24-26 pooled per world and
over the worlds the bar names (handset, cpu_voxel0.04, the x0.5 world); the MPC's identification against the
world's true scale where one exists (the x0.5 and x2 worlds: the log after 3 s of soil contact). WHO (default mpc)
names the MPC variant (experiments/mpc_runs.py) the seeds 24-26 pooling and the bar read. Where both runs have the
episode-age bins, each soil family's RMSE at the teacher's episode ages beside gate 3 (age_matched_rmse).
"""

from __future__ import annotations

import json
import sys
import tomllib
from importlib import resources
from pathlib import Path

from planner_summary import family_rows, gates, pool_seeds
from softtrack.eval.metrics import age_matched_rmse

WHO = ("teacher", "planner", "mpcnoid", "mpc", "mpcbank", "mpcfilt", "mpcbf")
POOLED_WORLDS = ("handset", "cpu_voxel0.04", "mpm_voxel0.01_v2_x0.5")
SCALE_NAMES = tuple(f"{m}_{k}" for m in ("sand", "mud") for k in ("stiffness", "damping", "friction", "lateral"))
UNIDENTIFIABLE = ("sand_damping", "mud_friction")  # sand has no rate term, the prior's mud no shear strength
SCALED = ("sand_stiffness", "mud_stiffness", "mud_damping")  # what the x0.5 / x2 worlds scale (and sand's damping, 0)


def parse(name: str):
    parts = name.split("_")
    mud = parts[-1] == "mud"
    seed = int(parts[-2 if mud else -1][1:])
    world = "_".join(parts[1:-2 if mud else -1])
    return parts[0], world, seed, mud


def identification(ev: dict) -> dict | None:
    """Per soil environment and identifiable scale: the largest relative error at or after 3 s of contact on that
    material, and the first logged error past 3 s; the bar reads the scales the world scaled (SCALED)."""
    truth = (ev.get("mpc") or {}).get("identification_truth") or {}
    if not truth.get("truth"):
        return None
    envs = ev["mpc"].get("soil_envs", [])
    log = ev["mpc"].get("identification_log", [])  # a bank's rows say each robot's form: the truth is the prior's
    out = []
    for i, env in enumerate(envs):
        row = {"env": env}
        for j, name in enumerate(SCALE_NAMES):
            if name in UNIDENTIFIABLE:
                continue
            m = j // 4
            after = [r["relative_error"][i][j] for k, r in enumerate(truth["log"]) if r["contact_s"][i][m] >= 3.0
                     and (k >= len(log) or log[k].get("form", [0] * len(envs))[i] == 0)]
            if after:
                row[name] = {"first_after_3s": after[0], "max_abs_after_3s": max(abs(x) for x in after),
                             "logs_after_3s": len(after)}
        out.append(row)
    worst = [v["max_abs_after_3s"] for r in out for k, v in r.items() if k in SCALED]
    other = [v["max_abs_after_3s"] for r in out for k, v in r.items() if k not in SCALED and k != "env"]
    return {"truth": truth["truth"], "per_env": out, "max_abs_error_after_3s": max(worst) if worst else None,
            "within_25pct": (max(worst) <= 0.25) if worst else None,
            "max_abs_error_after_3s_unscaled_kinds": max(other) if other else None}


def identification_figure(ev: dict, path: Path) -> None:
    """The scales the MPC identified, second by second, in the worlds with a true scale (and the prior's own)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [(n, e) for n, e in sorted(ev.items()) if n.startswith("mpc_") and
            ((e.get("mpc") or {}).get("identification_truth") or {}).get("truth")]
    if not runs:
        return
    fig, axes = plt.subplots(1, len(runs), figsize=(4.2 * len(runs) + 2.6, 3.6), squeeze=False, sharey=True)
    for ax, (name, e) in zip(axes[0], runs):
        m = e["mpc"]
        log = m["identification_log"]
        t = [r["t_s"] for r in log]
        truth = m["identification_truth"]["truth"]
        names, per = list(e["families"]), max(len(e["clips"]), 1)  # environments: families outermost, then clips
        fams = {env: names[env // per] for env in m["soil_envs"]}
        for i, env in enumerate(m["soil_envs"]):
            for j, (sn, style) in enumerate((("sand_stiffness", "-"), ("mud_stiffness", "--"), ("mud_damping", ":"))):
                k = SCALE_NAMES.index(sn)
                ys = [r["scales"][i][k] for r in log]
                if max(abs(y - 1) for y in ys) > 1e-9:
                    ax.plot(t, ys, style, lw=1, color=f"C{i % 10}", label=f"env {env} {fams.get(env, '')} {sn}")
        ax.axhline(truth["stiffness"], color="k", lw=0.8)
        ax.axhspan(truth["stiffness"] * 0.75, truth["stiffness"] * 1.25, color="0.9", zorder=0)
        ax.set_yscale("log")
        ax.set_title(name.replace("mpc_", "world ").replace("_s", ", seed "), fontsize=9)
        ax.set_xlabel("robot time (s)")
    axes[0][0].set_ylabel("identified scale (truth: black, ±25 %: grey)")
    handles, labels = axes[0][-1].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=6, loc="center right")
    fig.tight_layout(rect=(0, 0, 1 - 2.6 / (4.2 * len(runs) + 2.6), 1))
    fig.savefig(path, dpi=110)


def main(argv=None) -> None:
    args = argv or sys.argv[1:]
    runs, out = map(Path, args[:2])
    variant = args[2] if len(args) > 2 else "mpc"
    g = tomllib.loads(resources.files("softtrack").joinpath("data", "plans", "cpu.toml").read_text())["gates"]
    walls, commands = {}, {}
    for line in (runs / "walls.txt").read_text().splitlines():
        name, rc, wall = line.split(maxsplit=2)
        w = wall.split("=", 1)[1]
        walls[name] = {"rc": int(rc.split("=")[1]), "wall_s": float(w) if w.replace(".", "", 1).isdigit() else None}
    for line in (runs / "commands.txt").read_text().splitlines():
        name, cmd = line.split(": ", 1)
        commands[name] = cmd
    ev = {d.name: json.loads((d / "evaluation.json").read_text()) for d in sorted(runs.iterdir())
          if d.is_dir() and (d / "evaluation.json").exists()}
    doc = {"what": "issue 43: the MPC (its own soil model and state estimate) against the teacher in worlds whose soil "
                   "it was never given; the oracle planner and the MPC without identification beside it",
           "prior": "mpm_voxel0.01_v2 (the calibrated default; the default world is the MPC's own prior and does not "
                    "count for the bars)", "gate_thresholds": g, "runs": {}, "table": {}, "pooled": {}}
    for name, e in ev.items():
        who, world, seed, mud = parse(name)
        m = e.get("mpc") or e.get("planner") or {}
        receipt = json.loads((runs / name / "receipt.json").read_text())
        doc["runs"][name] = {"command": commands.get(name), **walls.get(name, {}), "wall_s": receipt.get("wall_time_s"),
                             "git": receipt.get("git"), "who": who, "world": world,
                             "seed": seed, "families": family_rows(e),
                             "planning_s_per_step": m.get("planning_s_per_step"),
                             "scales_end": m.get("scales_end"), "identification": identification(e),
                             "estimate": m.get("estimate")}
    for name, e in ev.items():
        who, world, seed, mud = parse(name)
        if who == "teacher":
            continue
        t = ev.get(f"teacher_{world}_s{seed}")
        if t is None:
            continue
        fams = list(e["families"])
        tf = {f: t["families"][f] for f in fams}
        row = gates(tf, e["families"], g) if not mud else {
            "mud_failures": [t["families"]["mud"]["task_failures"], e["families"]["mud"]["task_failures"]],
            "mud_root_rmse_m": [t["families"]["mud"]["root_rmse_m"], e["families"]["mud"]["root_rmse_m"]]}
        ages = {f: age_matched_rmse(tf[f], e["families"][f]) for f in fams
                if f != "ground" and "by_episode_age" in tf[f] and "by_episode_age" in e["families"][f]}
        if ages:
            row["at_teacher_ages"] = ages
        doc["table"].setdefault(f"{world}_s{seed}", {})[who + ("_mud" if mud else "")] = row
    for world in sorted({parse(n)[1] for n in ev}):
        seeds = [s for s in (24, 25, 26) if f"{variant}_{world}_s{s}" in ev and f"teacher_{world}_s{s}" in ev]
        if len(seeds) == 3:
            t = pool_seeds([ev[f"teacher_{world}_s{s}"] for s in seeds])
            p = pool_seeds([ev[f"{variant}_{world}_s{s}"] for s in seeds])
            doc["pooled"][world] = {"seeds": seeds, **gates(t, p, g)}
    have = [w for w in POOLED_WORLDS if w in doc["pooled"]]
    if have:
        t = sum(doc["pooled"][w]["pooled_soil_failures"][0] for w in have)
        p = sum(doc["pooled"][w]["pooled_soil_failures"][1] for w in have)
        doc["pooled_bar"] = {"worlds": have, "complete": len(have) == len(POOLED_WORLDS), "teacher": t, "mpc": p,
                             "variant": variant,
                             "fraction": p / t if t else None, "bar": "at most a third", "pass": p * 3 <= t}
    from softtrack.provenance import write_json

    write_json(out, doc)
    identification_figure(ev, out.with_suffix(".png"))
    cols = [w for w in WHO[1:] if any(w in row or w + "_mud" in row for row in doc["table"].values())]
    print("| world, seed | teacher | " + " | ".join(cols) + " |")
    print("|---" * (len(cols) + 2) + "|")
    for key, row in sorted(doc["table"].items()):
        def cell(who):
            r = row.get(who)
            if r is None:
                r = row.get(who + "_mud")
                return f"mud {r['mud_failures'][1]}" if r else "–"
            return f"{r['pooled_soil_failures'][1]} ({r['passed']}/5)"
        t = next(iter(row.values()))
        tv = t["pooled_soil_failures"][0] if "pooled_soil_failures" in t else f"mud {t['mud_failures'][0]}"
        print(f"| {key} | {tv} | " + " | ".join(cell(w) for w in cols) + " |")
    print(json.dumps({"pooled": doc["pooled"], "pooled_bar": doc.get("pooled_bar")}, indent=1, default=str)[:3000])


if __name__ == "__main__":
    main()
