"""Training throughput on surrogate soil: transitions per second of collection + PPO update for
1, 16 and 64 environments on this machine under the report's training profile, and at 64
environments under the cpu profile (rl.config.PROFILES), with where the time goes (simulation,
teacher, residual, critic, optimizer), all from one run.

Each size runs WARMUP untimed rollouts and then ROLLOUTS timed rollouts of 24 control
steps with the report's PPO settings (four epochs over the whole batch, critic 2048-...-512).
"simulation" is the host + soil + observation/reward code; "critic" the value passes before
the update; "optimizer" the four PPO epochs (actor and critic forward/backward and AdamW).
The environments cycle over the four evaluation families (ground, sand, mud, mixed_rocks):
64 robots need 16 exclusive tiles of each, and the map has only 8 sand+mud tiles.
Also the cpu profile at 64 environments split over two `torchrun` processes (gloo, per-environment
streams: docs/scaling.md), timed from its train.jsonl over the same rollouts after the same warm-up.
Target (issue 14): the cpu profile >= 1,000 transitions/s at 64 environments and >= 3x the report
profile measured in the same run (in one process or over two; both are printed).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from softtrack.env.tracking_env import EnvConfig
from softtrack.provenance import RunDir
from softtrack.rl.config import TrainConfig, effective
from softtrack.rl.train import GRADIENT_DIAGNOSTIC_EVERY, Trainer

ROLLOUTS = 2
WARMUP = 4  # untimed rollouts first: Warp kernels, and each new tile's MuJoCo model compiles once per run (~0.1 s)
SIZES = (1, 16, 64)
CPU_TARGET_TPS = 1000.0
CPU_TARGET_RATIO = 3.0


def measure(envs: int, profile: str = "report", rollouts: int = ROLLOUTS, device: str = "cpu") -> dict:
    with tempfile.TemporaryDirectory() as d:
        env = EnvConfig(families=("ground", "sand", "mud", "mixed_rocks"))
        env = replace(env, soil=replace(env.soil, device=device))
        cfg = effective(TrainConfig(envs=envs, rollouts=rollouts + WARMUP, out=Path(d), env=env, profile=profile))
        tr = Trainer(cfg, RunDir(Path(d), "bench", cfg), progress=False)
        with open(Path(d) / "train.jsonl", "a") as log:
            cfg_warm = cfg
            tr.cfg = replace(cfg, rollouts=WARMUP)  # compiles kernels and the first tiles' host models
            tr.train(log)
            tr.timers = {k: 0.0 for k in tr.timers}
            tr.cfg = cfg_warm
            t = time.perf_counter()
            tr.train(log)
            wall = time.perf_counter() - t
    transitions = rollouts * 24 * envs
    shares = {k: v / wall for k, v in tr.timers.items()}
    return {"profile": profile, "envs": envs, "transitions": transitions, "wall_s": wall, "transitions_per_s": transitions / wall,
            "shares": shares}


def measure_torchrun(envs: int, profile: str, rollouts: int, processes: int = 2, device: str = "cpu") -> dict:
    """The same measurement with the environments split over ``processes`` torchrun processes: the
    timed rollouts' collect + update seconds from train.jsonl (WARMUP rollouts first, untimed)."""
    with tempfile.TemporaryDirectory() as d:
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={processes}",
               "-m", "softtrack.cli", "train", "--profile", profile, "--envs", str(envs),
               "--rollouts", str(WARMUP + rollouts), "--env.families", "ground", "sand", "mud", "mixed_rocks",
               "--env.streams", "per-env", "--device", device, "--checkpoint-every", str(WARMUP + rollouts),
               "--out", str(Path(d) / "run")]
        subprocess.run(cmd, check=True, capture_output=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
        lines = [json.loads(x) for x in (Path(d) / "run" / "train.jsonl").read_text().splitlines()]
    timed = lines[WARMUP:]
    wall = sum(x["collect_s"] + x["update_s"] for x in timed)
    transitions = rollouts * 24 * envs
    return {"profile": profile, "envs": envs, "processes": processes, "transitions": transitions, "wall_s": wall,
            "transitions_per_s": transitions / wall}


def main(device: str = "cpu") -> dict:
    """``device``: soil kernels and networks (make bench DEVICE=...)."""
    # the cpu row over GRADIENT_DIAGNOSTIC_EVERY rollouts, so it pays for one gradient-agreement measurement
    rows = [measure(n, device=device) for n in SIZES] + [measure(SIZES[-1], "cpu", GRADIENT_DIAGNOSTIC_EVERY, device)]
    print(f"{'profile':>8} {'envs':>5} {'transitions/s':>14} " + " ".join(f"{k:>10}" for k in rows[0]["shares"])
          + "  (share of wall time)")
    for r in rows:
        print(f"{r['profile']:>8} {r['envs']:5d} {r['transitions_per_s']:14.1f} "
              + " ".join(f"{v:10.1%}" for v in r["shares"].values()))
    base = rows[0]["transitions_per_s"]
    for r in rows[1:len(SIZES)]:
        print(f"report, {r['envs']} environments: {r['transitions_per_s'] / base:.2f}x the transitions/s of one")
    cpu, report = rows[-1]["transitions_per_s"], rows[len(SIZES) - 1]["transitions_per_s"]
    two = measure_torchrun(SIZES[-1], "cpu", GRADIENT_DIAGNOSTIC_EVERY, 2, device)
    cpu2 = two["transitions_per_s"]
    for label, tps in (("one process", cpu), ("two torchrun processes", cpu2)):
        ok_row = tps >= CPU_TARGET_TPS and tps / report >= CPU_TARGET_RATIO
        print(f"cpu profile at {SIZES[-1]} environments, {label}: {tps:.0f} transitions/s (target >= "
              f"{CPU_TARGET_TPS:.0f}), {tps / report:.2f}x the report profile (target >= {CPU_TARGET_RATIO:.0f}x): "
              f"{'PASS' if ok_row else 'FAIL'}")
    best = max(cpu, cpu2)
    ok = best >= CPU_TARGET_TPS and best / report >= CPU_TARGET_RATIO
    return {"rows": rows, "cpu_over_report": cpu / report, "torchrun_cpu": two, "torchrun_cpu_over_report": cpu2 / report,
            "passed_by": ("two torchrun processes" if cpu2 >= cpu else "one process") if ok else None, "pass": ok}


if __name__ == "__main__":
    main()
