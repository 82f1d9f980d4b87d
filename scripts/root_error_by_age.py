"""Root position error by episode age: does a policy that survives longer pay for it in root RMSE?
Root RMSE pools every step, and every reset restarts the clip with the reference placed at the
robot, so errors that grow with age favour a policy whose episodes end early.

    python scripts/root_error_by_age.py --policy teacher --families ground sand mud mixed_rocks --out age.json
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from softtrack.eval.evaluate import EvaluateConfig, run_evaluation
from softtrack.provenance import write_json
from softtrack.soil.config import SoilConfig

BINS_S = (0.0, 2.0, 4.0, 6.0, 8.0, 10.0)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default="teacher", help="as `softtrack evaluate --policy`")
    ap.add_argument("--families", nargs="+", default=["ground", "sand", "mud", "mixed_rocks"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[23])
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    acc: dict = {f: {"sq": np.zeros(len(BINS_S) - 1), "n": np.zeros(len(BINS_S) - 1)} for f in a.families}
    for seed in a.seeds:
        with tempfile.TemporaryDirectory() as d:
            cfg = EvaluateConfig(policy=a.policy, families=tuple(a.families), seed=seed, out=Path(d) / "ev",
                                 soil=SoilConfig(backend="surrogate"))
            res = run_evaluation(cfg, progress=False)
        runner = res["_runner"]
        err = runner.step_errors()
        ep = err["episode"]  # (steps, N)
        dt = runner.host.control_dt
        age = np.zeros_like(err["sq_root"])
        for e in range(ep.shape[1]):
            start = np.r_[0, np.flatnonzero(np.diff(ep[:, e])) + 1]
            idx = np.arange(len(ep))
            age[:, e] = (idx - start[np.searchsorted(start, idx, side="right") - 1] + 1) * dt
        for e, task in enumerate(runner.tasks):
            b = np.clip(np.digitize(age[:, e], BINS_S) - 1, 0, len(BINS_S) - 2)
            np.add.at(acc[task.family]["sq"], b, err["sq_root"][:, e])
            np.add.at(acc[task.family]["n"], b, 1)
    out = {"policy": a.policy, "seeds": a.seeds, "bins_s": list(BINS_S), "families": {}}
    for f, v in acc.items():
        rms = np.sqrt(v["sq"] / np.maximum(v["n"], 1))
        out["families"][f] = {"root_rms_m": [round(float(x), 4) if n else None for x, n in zip(rms, v["n"])],
                              "robot_seconds": [round(float(n * dt), 2) for n in v["n"]]}
        cells = [f"{x:.3f}({n * dt:.0f}s)" if n else "-" for x, n in zip(rms, v["n"])]
        print(f"{f:12s} root RMS by age {BINS_S}: " + " ".join(cells))
    write_json(a.out, out)
    return out


if __name__ == "__main__":
    main()
