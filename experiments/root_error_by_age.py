"""Root position and planar-velocity error by episode age: does a policy that survives longer pay for it in RMSE?
Root RMSE pools every step, and every reset restarts the clip with the reference placed at the
robot, so errors that grow with age favour a policy whose episodes end early. Pooled over the age
bins the numbers are the evaluation's own RMSEs (checked for every seed).

    python experiments/root_error_by_age.py --policy teacher --families ground sand mud mixed_rocks --out age.json
    python experiments/root_error_by_age.py --policy CKPT --families mud --edges 0 0.5 1 2 4 --out age.json

Journal entries:
    docs/journal/2026-12-16-learning-over-ten-seeds.md
    docs/journal/2026-12-19-lambda-1-gain-does-not-repeat.md
    docs/journal/2026-12-20-learner-or-training-windows.md
(an experiment script, kept with the entries that use it: run it from the repository root)
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

import numpy as np

from softtrack.eval.evaluate import EvaluateConfig, run_evaluation
from softtrack.provenance import write_json
from softtrack.soil.config import SoilConfig
from softtrack.terrain.families import FAMILIES

BINS_S = (0.0, 2.0, 4.0, 6.0, 8.0, 10.0)


def episode_age_s(episode: np.ndarray, control_dt: float) -> np.ndarray:
    """(steps, N) episode ids -> the age (s) of each logged step: k * control_dt on the k-th step since the
    environment's last reset (a failing step keeps its episode's id: it is logged before the reset)."""
    idx = np.broadcast_to(np.arange(episode.shape[0])[:, None], episode.shape)
    new = np.ones(episode.shape, dtype=bool)
    new[1:] = episode[1:] != episode[:-1]
    return (idx - np.maximum.accumulate(np.where(new, idx, 0), axis=0) + 1) * control_dt


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default="teacher", help="as `softtrack evaluate --policy`")
    ap.add_argument("--families", nargs="+", default=["ground", "sand", "mud", "mixed_rocks"],
                    choices=FAMILIES)
    ap.add_argument("--clips", nargs="+", default=["dev"], help="as `softtrack evaluate --clips`")
    ap.add_argument("--seeds", type=int, nargs="+", default=[23])
    ap.add_argument("--duration", type=float, default=10.0, help="robot-seconds per clip and family")
    ap.add_argument("--edges", type=float, nargs="+", default=list(BINS_S),
                    help="age bin edges (s), increasing from 0; older steps count in the last bin")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    edges = np.asarray(a.edges, float)
    if len(edges) < 2 or edges[0] != 0 or np.any(np.diff(edges) <= 0):
        raise SystemExit(f"--edges {a.edges}: at least two, starting at 0, increasing")
    nb = len(edges) - 1
    acc = {f: {k: np.zeros(nb) for k in ("sq", "sq_vel", "n")} for f in a.families}
    failures = {f: 0 for f in a.families}
    for seed in a.seeds:
        with tempfile.TemporaryDirectory() as d:
            cfg = EvaluateConfig(policy=a.policy, families=tuple(a.families), clips=tuple(a.clips), seed=seed,
                                 duration=a.duration, out=Path(d) / "ev", soil=SoilConfig(backend="surrogate"))
            res = run_evaluation(cfg, progress=False)
        runner = res["_runner"]
        err = runner.step_errors()
        dt = runner.host.control_dt
        b = np.clip(np.digitize(episode_age_s(err["episode"], dt), edges, right=True) - 1, 0, nb - 1)
        for f in a.families:
            cols = [e for e, t in enumerate(runner.tasks) if t.family == f]
            sq, sq_vel, bf = err["sq_root"][:, cols], err["sq_planar_vel"][:, cols], b[:, cols]
            for key, v in (("sq", sq), ("sq_vel", sq_vel), ("n", np.ones_like(sq))):
                np.add.at(acc[f][key], bf.ravel(), v.ravel())
            fam = res["families"][f]
            failures[f] += fam["task_failures"]
            for k, v in (("root_rmse_m", sq), ("planar_velocity_rmse_mps", sq_vel)):  # bins pool back exactly
                if not math.isclose(math.sqrt(v.mean()), fam[k], rel_tol=1e-9):
                    raise SystemExit(f"seed {seed} {f}: pooled {k} {math.sqrt(v.mean())} != evaluation's {fam[k]}")
    out = {"policy": a.policy, "seeds": a.seeds, "clips": a.clips, "duration_per_clip_s": a.duration,
           "bins_s": [float(x) for x in edges], "families": {}}
    for f, v in acc.items():
        n = np.maximum(v["n"], 1)
        rms, vel = np.sqrt(v["sq"] / n), np.sqrt(v["sq_vel"] / n)
        out["families"][f] = {"task_failures": failures[f],
                              "root_rms_m": [round(float(x), 4) if c else None for x, c in zip(rms, v["n"])],
                              "planar_velocity_rms_mps": [round(float(x), 4) if c else None for x, c in zip(vel, v["n"])],
                              "robot_seconds": [round(float(c * dt), 2) for c in v["n"]]}
        cells = [f"{x:.3f}/{y:.3f}({c * dt:.0f}s)" if c else "-" for x, y, c in zip(rms, vel, v["n"])]
        print(f"{f:12s} {failures[f]:3d} failures; root m / planar velocity m/s by age {a.edges}: " + " ".join(cells))
    write_json(a.out, out)
    return out


if __name__ == "__main__":
    main()
