"""Training throughput on surrogate soil: transitions per second of collection + PPO update for
1, 16 and 64 environments on this machine, and where the time goes (simulation, teacher,
residual, critic, optimizer), all from one run.

Each size runs one warm-up rollout (not timed) and then ROLLOUTS timed rollouts of 24 control
steps with the report's PPO settings (four epochs over the whole batch, critic 2048-...-512).
"simulation" is the host + soil + observation/reward code; "critic" the value passes before
the update; "optimizer" the four PPO epochs (actor and critic forward/backward and AdamW).
The environments cycle over the four evaluation families (ground, sand, mud, mixed_rocks):
64 robots need 16 exclusive tiles of each, and the map has only 8 sand+mud tiles.
No target is set by the issue; the numbers are printed for the README.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from softtrack.env.tracking_env import EnvConfig
from softtrack.provenance import RunDir
from softtrack.rl.config import TrainConfig
from softtrack.rl.train import Trainer

ROLLOUTS = 2
SIZES = (1, 16, 64)


def measure(envs: int) -> dict:
    with tempfile.TemporaryDirectory() as d:
        env = EnvConfig(families=("ground", "sand", "mud", "mixed_rocks"))
        cfg = TrainConfig(envs=envs, rollouts=ROLLOUTS + 1, out=Path(d), env=env)
        tr = Trainer(cfg, RunDir(Path(d), "bench", cfg), progress=False)
        with open(Path(d) / "train.jsonl", "a") as log:
            cfg_warm = cfg
            tr.cfg = TrainConfig(envs=envs, rollouts=1, out=Path(d), env=env)
            tr.train(log)
            tr.timers = {k: 0.0 for k in tr.timers}
            tr.cfg = cfg_warm
            t = time.perf_counter()
            tr.train(log)
            wall = time.perf_counter() - t
    transitions = ROLLOUTS * 24 * envs
    shares = {k: v / wall for k, v in tr.timers.items()}
    return {"envs": envs, "transitions": transitions, "wall_s": wall, "transitions_per_s": transitions / wall,
            "shares": shares}


def main() -> dict:
    rows = [measure(n) for n in SIZES]
    print(f"{'envs':>5} {'transitions/s':>14} " + " ".join(f"{k:>10}" for k in rows[0]["shares"]) + "  (share of wall time)")
    for r in rows:
        print(f"{r['envs']:5d} {r['transitions_per_s']:14.1f} " + " ".join(f"{v:10.1%}" for v in r["shares"].values()))
    base = rows[0]["transitions_per_s"]
    for r in rows[1:]:
        print(f"{r['envs']} environments: {r['transitions_per_s'] / base:.2f}x the transitions/s of one")
    return {"rows": rows, "pass": True}


if __name__ == "__main__":
    main()
