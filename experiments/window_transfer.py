"""Do the planner's corrections carry from window to window when the windows move like the dev clips?
(docs/journal/2026-12-21-distillation.md, "On the soil: the label measurements again")

    .venv/bin/python experiments/window_transfer.py OUT.json \\
        --set train=runs/distill-v6/labels/round0_mud/labels.npz --set fast=runs/fast-labels/labels.npz

Each --set NAME=labels.npz is one label file (a distillation chunk's, or experiments/label_repeatability.py's),
its windows the clip names. For each set: leave-one-window-out ridge R^2 of the leg corrections for every input
set of distill_loco.py (pooled as there: residuals over each held-out window's variance about its own mean), the
share of the labels' variance that is a per-window mean, the same R^2 with labels and inputs taken about each
window's own mean (does the part of a label that varies within a window follow the state alike on every window?),
inputs with their causal running means added (--running-mean-s), and, for a set with more windows than the smallest,
the same R^2 on random subsets of the smallest set's window count (so that sets of unequal size compare). For
each ordered pair of sets: fitted on every window of one, predicting each window of the other (the same pooled
R^2). --pooled-curve: the sets pooled, R^2 against the number of windows fitted. With two planners' labels in
a file, the repeatability ceiling split into the windows' means and the part within windows. A diagnostic: the
fast windows are the dev and reserved clips, which no candidate may be trained on.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np

from distill_loco import input_variants, pooled_r2
from softtrack.provenance import write_json
from softtrack.robot import G1Spec

SUBSET_VARIANTS = ("student inputs (967)", "mean only",
                   "previous actions zeroed, + the simulator's state and the soil under the feet (privileged)")


def transfer_r2(fa: np.ndarray, ya: np.ndarray, fb: np.ndarray, yb: np.ndarray, wb: np.ndarray, lam: float) -> float:
    """Ridge fitted on every row of A (standardised by A, intercept unpenalised), R^2 on B pooled over B's windows."""
    mu, sd, ym = fa.mean(0), fa.std(0) + 1e-3, ya.mean(0)
    a, b = (fa - mu) / sd, (fb - mu) / sd
    coef = np.linalg.solve(a.T @ a + lam * np.eye(a.shape[1]), a.T @ (ya - ym))
    pred = b @ coef + ym
    tot = sum(((yb[wb == w] - yb[wb == w].mean(0)) ** 2).sum() for w in set(wb.tolist()))
    return float(1 - ((pred - yb) ** 2).sum() / tot)


def between_window_share(y: np.ndarray, w: np.ndarray) -> float:
    """The share of the labels' variance about their overall mean that is each window's own mean."""
    total = ((y - y.mean(0)) ** 2).sum()
    within = sum(((y[w == k] - y[w == k].mean(0)) ** 2).sum() for k in set(w.tolist()))
    return float(1 - within / total)


def demeaned(v: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Each window's rows minus that window's mean."""
    out = v.astype(np.float64).copy()
    for k in set(w.tolist()):
        out[w == k] -= out[w == k].mean(0)
    return out


def split_ceilings(la: np.ndarray, lb: np.ndarray, w: np.ndarray) -> dict:
    """Two planners' labels of the same states: the repeatability ceiling (1 - E|a - b|^2 / 2 Var a) of the
    windows' mean labels, and of the labels about their window's mean (the part a fit across windows learns)."""
    ks = sorted(set(w.tolist()))
    ma, mb = (np.array([v[w == k].mean(0) for k in ks]) for v in (la, lb))
    da, db = demeaned(la, w), demeaned(lb, w)
    return {"window_means_correlation": float(np.corrcoef(ma.ravel(), mb.ravel())[0, 1]),
            "ceiling_r2_window_means": float(1 - ((ma - mb) ** 2).sum() / (2 * ((ma - la.mean(0)) ** 2).sum())),
            "ceiling_r2_within_windows": float(1 - ((da - db) ** 2).sum() / (2 * (da ** 2).sum())),
            "ceiling_r2": float(1 - ((la - lb) ** 2).sum() / (2 * ((la - la.mean(0)) ** 2).sum()))}


def subset_r2(s: dict, picks: list[list[str]], lambdas) -> dict:
    """Leave-one-window-out R^2 of SUBSET_VARIANTS on each window subset of ``picks``: mean, min and max."""
    sub = {}
    for v in (v for v in SUBSET_VARIANTS if v in s["x"]):
        vals = {f"{lam:g}": [] for lam in lambdas}
        for p in picks:
            keep = np.isin(s["w"], p)
            for lam in lambdas:
                vals[f"{lam:g}"].append(pooled_r2(s["x"][v][keep], s["y"][keep], s["w"][keep], lam))
        sub[v] = {k: {"mean": float(np.mean(x)), "min": float(np.min(x)), "max": float(np.max(x))}
                  for k, x in vals.items()}
    return sub


def running_means(x: np.ndarray, w: np.ndarray, step: np.ndarray, tau_steps: float) -> np.ndarray:
    """Causal exponentially weighted means of each window's rows over its control steps (time constant
    tau_steps): the slow part of what the student has seen so far, as a recurrent input could keep it."""
    out = np.empty_like(x, dtype=np.float64)
    alpha = 1.0 / max(tau_steps, 1.0)
    for k in set(w.tolist()):
        idx = np.flatnonzero(w == k)
        idx = idx[np.argsort(step[idx], kind="stable")]
        m = x[idx[0]].astype(np.float64)
        for i in idx:
            m = (1 - alpha) * m + alpha * x[i]
            out[i] = m
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--set", action="append", required=True, metavar="NAME=LABELS_NPZ",
                    help="a named label file (at least one; two or more for the transfer table)")
    ap.add_argument("--lambdas", type=float, nargs="+", default=[1e2, 1e4])
    ap.add_argument("--subsets", type=int, default=20, help="random window subsets per larger set")
    ap.add_argument("--seed", type=int, default=0, help="the subsets' generator")
    ap.add_argument("--running-mean-s", type=float, nargs="*", default=[0.5, 2.0],
                    help="time constants (s) of running means of the inputs (previous actions zeroed) added as inputs")
    ap.add_argument("--pooled-curve", type=int, nargs="*", default=[],
                    help="window counts: the sets pooled (windows named SET/CLIP), leave-one-window-out R^2 on --subsets "
                         "random subsets of each count (the whole pool once): does R^2 rise with more windows?")
    ap.add_argument("--control-hz", type=float, default=50.0, help="control steps per second of the label files")
    a = ap.parse_args(argv)
    legs = np.array(G1Spec().leg_mask) > 0
    sets = {}
    for spec in a.set:
        name, _, path = spec.partition("=")
        if not path:
            ap.error(f"--set wants NAME=LABELS_NPZ, got {spec!r}")
        with np.load(path) as z:
            twins = z["labels"][:2, :, legs].astype(np.float64) if "labels" in z.files else None
            z = {k: z[k] for k in z.files if k != "labels"}
        x = input_variants(z)
        for tau in a.running_mean_s:
            slow = running_means(x["previous actions zeroed"], z["clip"], z["step"], tau * a.control_hz)
            x[f"previous actions zeroed, + their running means over {tau:g} s"] = np.c_[x["previous actions zeroed"], slow]
        sets[name] = {"path": path, "y": z["label"][:, legs].astype(np.float64), "w": z["clip"], "x": x, "twins": twins}
    common = set.intersection(*(set(s["x"]) for s in sets.values()))
    smallest = min(len(set(s["w"].tolist())) for s in sets.values())
    rng = np.random.default_rng(a.seed)
    out = {"sets": {}, "transfer": {}, "lambdas": a.lambdas, "running_mean_s": a.running_mean_s}
    for name, s in sets.items():
        windows = sorted(set(s["w"].tolist()))
        rec = {"path": s["path"], "labels": int(len(s["y"])), "windows": windows,
               "mean_abs_label": float(np.abs(s["y"]).mean()),
               "between_window_share_of_variance": between_window_share(s["y"], s["w"]),
               "loo_r2_legs": {v: {f"{lam:g}": pooled_r2(f, s["y"], s["w"], lam) for lam in a.lambdas}
                               for v, f in s["x"].items()},
               # the same with labels and inputs taken about each window's own mean: does the part of a label that
               # varies within a window follow the state the same way on every window (the window's mean given)?
               "loo_r2_legs_within_window": {v: {f"{lam:g}": pooled_r2(demeaned(f, s["w"]), demeaned(s["y"], s["w"]),
                                                                       s["w"], lam) for lam in a.lambdas}
                                             for v, f in s["x"].items() if f.shape[1]}}
        if s["twins"] is not None:  # two planners labelled the same states (label_repeatability.py)
            rec["repeatability_split"] = split_ceilings(s["twins"][0], s["twins"][1], s["w"])
        if len(windows) > smallest:
            picks = [sorted(rng.choice(windows, smallest, replace=False).tolist()) for _ in range(a.subsets)]
            rec[f"loo_r2_legs_on_{smallest}_window_subsets"] = subset_r2(s, picks, a.lambdas)
        out["sets"][name] = rec
        print(f"{name}: {rec['labels']} labels, {len(windows)} windows, between-window share "
              f"{rec['between_window_share_of_variance']:.2f}", rec.get("repeatability_split", ""), flush=True)
        for v, r in rec["loo_r2_legs"].items():
            print(f"  {v:72s} " + "  ".join(f"lambda {k}: {x:.3f}" for k, x in r.items()), flush=True)
        print("  within windows (labels and inputs about each window's mean):")
        for v, r in rec["loo_r2_legs_within_window"].items():
            print(f"  {v:72s} " + "  ".join(f"lambda {k}: {x:.3f}" for k, x in r.items()), flush=True)
    for (na, sa), (nb, sb) in itertools.permutations(sets.items(), 2):
        out["transfer"][f"{na} -> {nb}"] = t = {
            v: {f"{lam:g}": transfer_r2(sa["x"][v], sa["y"], sb["x"][v], sb["y"], sb["w"], lam) for lam in a.lambdas}
            for v in sorted(common)}
        print(f"fitted on {na}, predicting {nb}:", flush=True)
        for v, r in t.items():
            print(f"  {v:72s} " + "  ".join(f"lambda {k}: {x:.3f}" for k, x in r.items()), flush=True)
    if a.pooled_curve:
        names = [v for v in SUBSET_VARIANTS if v in common]
        pool = {"y": np.concatenate([s["y"] for s in sets.values()]),
                "w": np.concatenate([np.char.add(f"{n}/", s["w"].astype(str)) for n, s in sets.items()]),
                "x": {v: np.concatenate([s["x"][v] for s in sets.values()]) for v in names}}
        windows = sorted(set(pool["w"].tolist()))
        out["pooled_curve"] = curve = {"windows": windows}
        for k in a.pooled_curve:
            if not 2 <= k <= len(windows):
                ap.error(f"--pooled-curve {k}: between 2 and the pooled {len(windows)} windows")
            n = 1 if k == len(windows) else a.subsets
            curve[str(k)] = subset_r2(pool, [sorted(rng.choice(windows, k, replace=False).tolist()) for _ in range(n)],
                                      a.lambdas)
            print(f"pooled, {k} windows: " + "  ".join(f"{v}: {r[f'{a.lambdas[-1]:g}']['mean']:.3f}"
                                                      for v, r in curve[str(k)].items()), flush=True)
    write_json(a.out, out)


if __name__ == "__main__":
    main()
