"""Run the MPC study's evaluations one after another, resumably (docs/journal/2026-12-22-mpc.md).

    .venv/bin/python experiments/mpc_runs.py RUNS_DIR NAME [NAME ...]

Each NAME is WHO_WORLD_sSEED[_FAMILIES]: WHO is teacher, planner (the oracle), mpcnoid (the MPC without
identification), mpc, mpcbank (the bank of soil forms), mpcfilt (the attitude filter) or mpcbf (both); WORLD a
surrogate preset (default = mpm_voxel0.01_v2); FAMILIES `mud` for a mud-only
panel (else ground sand mud mixed_rocks). Every run is `softtrack evaluate ... --clips dev --duration 10` with the
policy's defaults; a finished run (evaluation.json present) is skipped, an unfinished one restarted with --force.
Appends `NAME rc=RC wall_s=S` to RUNS_DIR/walls.txt and `NAME: COMMAND` to RUNS_DIR/commands.txt.
"""

from __future__ import annotations

import shlex
import subprocess
import sys
import time
from pathlib import Path

PRESETS = {"default": "mpm_voxel0.01_v2"}
EXTRA = {"mpcnoid": ["--mpc.identify", "off"], "mpcbank": ["--mpc.identify", "bank"],
         "mpcfilt": ["--mpc.estimate", "filtered"], "mpcbf": ["--mpc.identify", "bank", "--mpc.estimate", "filtered"]}
"""The MPC variants' options beside the defaults."""


def command(runs: Path, name: str) -> list[str]:
    parts = name.split("_")
    who, seed = parts[0], int(parts[-1][1:]) if parts[-1].startswith("s") else None
    fams = ["ground", "sand", "mud", "mixed_rocks"]
    if parts[-1] == "mud":
        fams, seed = ["mud"], int(parts[-2][1:])
        world = "_".join(parts[1:-2])
    else:
        world = "_".join(parts[1:-1])
    preset = PRESETS.get(world, world)
    policy = "mpc" if who in EXTRA or who == "mpc" else {"teacher": "teacher", "planner": "planner"}[who]
    cmd = [".venv/bin/softtrack", "evaluate", "--policy", policy, "--soil", "surrogate", "--surrogate.preset", preset,
           "--families", *fams, "--clips", "dev", "--seed", str(seed), "--duration", "10", "--out", str(runs / name)]
    return cmd + EXTRA.get(who, [])


def main(argv=None) -> None:
    args = argv or sys.argv[1:]
    runs = Path(args[0])
    runs.mkdir(parents=True, exist_ok=True)
    for name in args[1:]:
        if (runs / name / "evaluation.json").exists():
            continue
        cmd = command(runs, name) + (["--force"] if (runs / name).exists() else [])
        with open(runs / "commands.txt", "a") as f:
            f.write(f"{name}: OMP_NUM_THREADS=1 {shlex.join(cmd)}\n")
        t0 = time.time()
        with open(runs / f"{name}.log", "w") as log:
            rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT, env={"OMP_NUM_THREADS": "1",
                                                                                  "PATH": "/usr/bin:/bin"})
        with open(runs / "walls.txt", "a") as f:
            f.write(f"{name} rc={rc} wall_s={time.time() - t0:.1f}\n")


if __name__ == "__main__":
    main()
