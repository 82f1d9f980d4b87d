"""Leave-one-window-out ridge regressions of one distillation label chunk: can any linear function of the
student's inputs, the candidate inputs or the simulator's state predict the planner's leg corrections on
a training window it was not fitted on? (docs/journal/2026-12-21-distillation.md)

    .venv/bin/python experiments/distill_loco.py runs/distill-v4 2 mud docs/data/distill_loco_v4_round2_2026-12-21.json

For each of the chunk's windows (clip names, every rate its own window): fit a standardised ridge on the
other windows' labels, predict the held-out window's; R^2 of the leg corrections pooled over the windows
(residuals over the sum of each window's variance about its own mean). "mean only" predicts the other
windows' mean label: a window-specific mean is the first thing it misses.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from softtrack.env.observations import history_term_slice
from softtrack.provenance import write_json
from softtrack.robot import G1Spec
from softtrack.teacher import OBS_SLICES


def pooled_r2(features: np.ndarray, y: np.ndarray, windows: np.ndarray, lam: float) -> float:
    res = tot = 0.0
    for w in sorted(set(windows)):
        te, tr = windows == w, windows != w
        # standardised features, the intercept (the training windows' mean label) not penalised: rows before
        # 2026-12-21 12:20 UTC penalised it too, which shrank the mean label towards zero at large lambda
        mu, sd, ym = features[tr].mean(0), features[tr].std(0) + 1e-3, y[tr].mean(0)
        a, b = (features[tr] - mu) / sd, (features[te] - mu) / sd
        coef = np.linalg.solve(a.T @ a + lam * np.eye(a.shape[1]), a.T @ (y[tr] - ym))
        res += ((b @ coef + ym - y[te]) ** 2).sum()
        tot += ((y[te] - y[te].mean(0)) ** 2).sum()
    return float(1 - res / tot)


def input_variants(z: dict) -> dict[str, np.ndarray]:
    """The input sets a ridge is fitted on, from one labels.npz (the candidate inputs where it has them)."""
    x = z["inputs"]
    no_prev = x.copy()
    no_prev[:, history_term_slice("prev_action")] = 0.0
    variants = {"student inputs (967)": x, "previous actions zeroed": no_prev, "mean only": np.zeros((len(x), 0))}
    if "teacher_obs" in z:
        obs = z["teacher_obs"].copy()
        obs[:, OBS_SLICES["actions"]] = 0.0
        state_xy_free = z["state"][:, 2:]
        variants |= {"previous actions zeroed, + teacher's observation and reference ahead":
                     np.c_[no_prev, obs, z["reference_ahead"]],
                     "previous actions zeroed, + the simulator's state (privileged)": np.c_[no_prev, state_xy_free],
                     "the simulator's state only (privileged)": state_xy_free}
    if "soil_under_feet" in z:
        soil = z["soil_under_feet"]
        variants |= {"previous actions zeroed, + the soil under the feet (privileged)": np.c_[no_prev, soil],
                     "previous actions zeroed, + the simulator's state and the soil under the feet (privileged)":
                     np.c_[no_prev, state_xy_free, soil],
                     "the soil under the feet only (privileged)": soil}
    return variants


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("round", type=int)
    ap.add_argument("family")
    ap.add_argument("out", type=Path)
    ap.add_argument("--lambdas", type=float, nargs="+", default=[1e2, 1e4])
    ap.add_argument("--target", choices=["label", "step"], default="label",
                    help="what is predicted: the label, or the step from the acting student's own correction (label "
                         "minus the student's correction; for student-centred labels, the part the planner adds)")
    ap.add_argument("--max-step", type=int, default=None,
                    help="only the labels of control steps below this (the first seconds of each window: states "
                         "shared with a shorter chunk of the same acting run)")
    a = ap.parse_args(argv)
    state = json.loads((a.run / "distill.json").read_text())
    chunk = next(c for c in state["rounds"][a.round]["chunks"] if c["family"] == a.family)
    legs = np.array(G1Spec().leg_mask) > 0
    with np.load(a.run / chunk["dir"] / "labels.npz") as z:
        z = dict(z)
    if a.max_step is not None:
        keep = z["step"] < a.max_step
        z = {k: v[keep] for k, v in z.items()}
    y = z["label"] - z["student"] if a.target == "step" else z["label"]
    y, windows = y[:, legs].astype(np.float64), z["clip"]
    variants = input_variants(z)
    out = {"run": str(a.run), "round": a.round, "family": a.family, "labels": int(len(y)),
           "windows": sorted(set(windows.tolist())), "acting": chunk["acting"], "max_step": a.max_step, "target": a.target,
           "r2_legs": {}}
    for name, f in variants.items():
        out["r2_legs"][name] = {f"{lam:g}": pooled_r2(f, y, windows, lam) for lam in a.lambdas}
        print(f"{name:72s} " + "  ".join(f"lambda {k}: {v:.3f}" for k, v in out["r2_legs"][name].items()), flush=True)
    write_json(a.out, out)


if __name__ == "__main__":
    main()
