"""Can an action-value learned from the planner's rollouts choose corrections on a window it has not seen?
(docs/journal/2026-12-21-distillation.md)

    .venv/bin/python experiments/action_value_probe.py src/softtrack/data/policies/soil-residual-v2.pt OUT_DIR \\
        --family mud --clips train@2.0 train:train01@1.0 train:train03@1.0 train:train05@1.0 train:train07@1.0 \\
        --seconds 1.2 --samples 64

A student acts on training clips as in a DAgger round; at every planning step the planner (PRIVILEGED: it
plans on the simulator) scores its K candidate leg corrections from the real state, and every (state,
candidate, score) is kept (PlannerPolicy.trials). A candidate's score is a deterministic function of the
state and the candidate (the trials replay the simulator bit for bit, without observation noise), so an
action-value needs no planner's random history. The advantage A(s, u) = score(s, u) - score(s, 0), as its
rank among the state's K candidates (the failure penalty gives the raw advantage heavy tails; the raw fit
is reported too), is regressed leave one window out on features of u alone (a fixed preference over
corrections: what the windows' mean label is to a label regression) and on u crossed with the principal
components of the student's 967 inputs (or of the privileged simulator state and soil under the feet).
On each held-out state the fitted model picks the best of the K recorded candidates; the probe reports
the true advantage of that pick as a fraction of the best candidate's, against the mean candidate's (0: no
better than a random pick, 1: the planner's own best), and the within-state correlation of the predicted
and true ranks.
Written: OUT_DIR/trials.npz, OUT_DIR/action_value.json (and the acting run in OUT_DIR/run).
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from acting_run import acting_student, add_acting_arguments, run_acting
from softtrack.distill.labels import LabelingPolicy
from softtrack.planner.config import PlannerConfig
from softtrack.planner.sampling import PlannerPolicy
from softtrack.provenance import save_npz, write_json


def features(u: np.ndarray, z: np.ndarray | None) -> np.ndarray:
    """(rows, F): u, u^2 and, with state components z, u crossed with z (a state-dependent preference)."""
    parts = [u, u ** 2]
    if z is not None:
        parts.append((u[:, :, None] * z[:, None, :]).reshape(len(u), -1))
    return np.concatenate(parts, axis=1)


def within_state_ranks(adv: np.ndarray) -> np.ndarray:
    """(states, K) each candidate's rank among its state's K, scaled to [0, 1] (robust to the failure penalty's tails)."""
    return adv.argsort(1).argsort(1) / (adv.shape[1] - 1.0)


def row_correlation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a, b = a - a.mean(1, keepdims=True), b - b.mean(1, keepdims=True)
    return (a * b).sum(1) / np.sqrt((a * a).sum(1) * (b * b).sum(1) + 1e-12)


def pick_fraction(adv: np.ndarray, pick: np.ndarray) -> np.ndarray:
    """The true advantage of each state's picked candidate, (pick - mean) / (best - mean) over its K."""
    best, mean = adv.max(1), adv.mean(1)
    ok = best - mean > 1e-9
    return (adv[np.arange(len(adv)), pick] - mean)[ok] / (best - mean)[ok]


def state_components(states: np.ndarray, tr: np.ndarray, te: np.ndarray, n_pc: int) -> tuple[np.ndarray, np.ndarray]:
    """The first n_pc principal components of the standardised states, fitted on the rows ``tr``, each scaled to
    unit spread there: (train rows, test rows)."""
    mu, sd = states[tr].mean(0), states[tr].std(0) + 1e-3
    x_tr, x_te = (states[tr] - mu) / sd, (states[te] - mu) / sd
    _, _, vt = np.linalg.svd(x_tr, full_matrices=False)
    z_tr, z_te = x_tr @ vt[:n_pc].T, x_te @ vt[:n_pc].T
    scale = z_tr.std(0) + 1e-6
    return z_tr / scale, z_te / scale


def loco(adv, cand, states, windows, n_pc: int | None, lam: float, target: str = "rank") -> dict:
    """Leave-one-window-out: fit the advantage (or its within-state rank) on the other windows, pick a
    candidate per held-out state."""
    P, K = adv.shape
    fit_to = within_state_ranks(adv) if target == "rank" else adv
    picked_frac, corr, r2_res, r2_tot = [], [], 0.0, 0.0
    for w in sorted(set(windows)):
        te, tr = windows == w, windows != w
        z_tr, z_te = state_components(states, tr, te, n_pc) if n_pc else (None, None)
        f_tr = features(cand[tr].reshape(-1, cand.shape[-1]), None if z_tr is None else np.repeat(z_tr, K, axis=0))
        f_te = features(cand[te].reshape(-1, cand.shape[-1]), None if z_te is None else np.repeat(z_te, K, axis=0))
        y_tr = fit_to[tr].reshape(-1)
        fm, fs, ym = f_tr.mean(0), f_tr.std(0) + 1e-6, y_tr.mean()
        a = (f_tr - fm) / fs
        coef = np.linalg.solve(a.T @ a + lam * np.eye(a.shape[1]), a.T @ (y_tr - ym))
        pred = (((f_te - fm) / fs) @ coef + ym).reshape(-1, K)
        true = fit_to[te]
        r2_res += ((pred - true) ** 2).sum()
        r2_tot += ((true - true.mean(1, keepdims=True)) ** 2).sum()
        corr.append(row_correlation(pred, true))
        picked_frac.append(pick_fraction(adv[te], np.argmax(pred, axis=1)))
    frac = np.concatenate(picked_frac)
    return {"target": target, "pick_fraction_of_best_mean": float(frac.mean()),
            "pick_fraction_of_best_median": float(np.median(frac)), "r2_within_state": float(1 - r2_res / r2_tot),
            "rank_correlation_within_state": float(np.concatenate(corr).mean()), "states": int(len(frac))}


def loco_mlp(adv, cand, states, windows, n_pc: int, epochs: int = 30, seed: int = 0) -> dict:
    """The same leave-one-window-out pick with a small network: (u, n_pc state components) -> the rank,
    128 x 128 tanh, Adam 1e-3, batches of 1,024 (a neural action-value at this data scale)."""
    import torch

    P, K = adv.shape
    ranks = within_state_ranks(adv)
    picked_frac, corr = [], []
    for w in sorted(set(windows)):
        te, tr = windows == w, windows != w
        z_tr, z_te = state_components(states, tr, te, n_pc)

        def rows(c, z):
            return np.concatenate([c.reshape(-1, c.shape[-1]), np.repeat(z, K, axis=0)], axis=1).astype(np.float32)

        f_tr, f_te = torch.from_numpy(rows(cand[tr], z_tr)), torch.from_numpy(rows(cand[te], z_te))
        y_tr = torch.from_numpy(ranks[tr].reshape(-1, 1).astype(np.float32))
        torch.manual_seed(seed)
        net = torch.nn.Sequential(torch.nn.Linear(f_tr.shape[1], 128), torch.nn.Tanh(), torch.nn.Linear(128, 128),
                                  torch.nn.Tanh(), torch.nn.Linear(128, 1))
        opt = torch.optim.Adam(net.parameters(), lr=1e-3)
        gen = torch.Generator().manual_seed(seed)
        for _ in range(epochs):
            for idx in torch.randperm(len(f_tr), generator=gen).split(1024):
                opt.zero_grad()
                torch.nn.functional.mse_loss(net(f_tr[idx]), y_tr[idx]).backward()
                opt.step()
        with torch.no_grad():
            pred = net(f_te).numpy().reshape(-1, K)
        corr.append(row_correlation(pred, ranks[te]))
        picked_frac.append(pick_fraction(adv[te], np.argmax(pred, axis=1)))
    frac = np.concatenate(picked_frac)
    return {"target": "rank", "model": "mlp 128x128", "epochs": epochs, "pick_fraction_of_best_mean": float(frac.mean()),
            "rank_correlation_within_state": float(np.concatenate(corr).mean()), "states": int(len(frac))}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_acting_arguments(ap, seconds=1.2, seed=103, samples=64)
    ap.add_argument("--components", type=int, nargs="+", default=[4, 16], help="principal components of the state")
    ap.add_argument("--lambdas", type=float, nargs="+", default=[1e1, 1e3])
    ap.add_argument("--analyse-only", action="store_true", help="reuse OUT_DIR/trials.npz")
    ap.add_argument("--mlp-epochs", type=int, default=30, help="epochs of the network action-value (0: skip it)")
    a = ap.parse_args(argv)
    if not a.analyse_only:
        teacher, student = acting_student(a)
        pcfg = replace(PlannerConfig(), horizon=a.horizon, samples=a.samples, mode="mppi")
        planner = PlannerPolicy(teacher, pcfg, a.seed)
        planner.trials = []
        lab = LabelingPolicy(student, planner, expert_acts=False)
        res = run_acting(a, lab, teacher, pcfg)
        names = np.array([t.clip.name for t in res["_runner"].tasks])
        steps = np.arange(0, len(lab.labels), pcfg.interval)[:len(planner.trials)]  # the control steps that planned
        save_npz(a.out / "trials.npz", cand=np.stack([t[0] for t in planner.trials]),
                 score=np.stack([t[1] for t in planner.trials]), failed=np.stack([t[2] for t in planner.trials]),
                 inputs=np.stack([lab.inputs[s] for s in steps]),
                 state=np.stack([np.c_[lab.extras["state"][s][:, 2:], lab.extras["soil_under_feet"][s]] for s in steps]),
                 clip=names)
    z = np.load(a.out / "trials.npz")
    cand, score = z["cand"], z["score"]  # (P, K, N, 12), (P, K, N)
    P, K, N = score.shape
    adv = (score - score[:, :1]).transpose(0, 2, 1).reshape(P * N, K)  # per (planning step, env): K advantages
    c = cand.transpose(0, 2, 1, 3).reshape(P * N, K, -1)
    windows = np.tile(z["clip"], P)
    inputs, state = z["inputs"].reshape(P * N, -1), z["state"].reshape(P * N, -1)
    out = {"student": a.student, "soil": a.soil, "family": a.family, "clips": a.clips, "seconds": a.seconds, "seed": a.seed,
           "samples": K, "horizon": a.horizon, "planning_states": int(P * N), "windows": sorted(set(windows.tolist())),
           "mean_best_advantage": float(adv.max(1).mean()), "mean_advantage": float(adv.mean()),
           "advantage_percentiles_1_10_50_90_99": np.percentile(adv, [1, 10, 50, 90, 99]).tolist(),
           "trial_failed_fraction": float(z["failed"].mean()),
           # fixed picks for scale: the zero correction (candidate 0) and the planner's warm-started plan (1)
           "reference_picks": {"zero correction": float(pick_fraction(adv, np.zeros(len(adv), int)).mean()),
                               "the planner's warm-started plan": float(pick_fraction(adv, np.ones(len(adv), int)).mean())},
           # do candidates nearer the warm-started plan rank higher? (the noisy candidates 2..K-1)
           "rank_correlation_with_closeness_to_the_plan": float(row_correlation(
               within_state_ranks(adv)[:, 2:], -np.linalg.norm(c[:, 2:] - c[:, 1:2], axis=2)).mean()),
           "models": {}}
    for lam in a.lambdas:
        out["models"][f"u only, lambda {lam:g}, raw advantage"] = loco(adv, c, inputs, windows, None, lam, "advantage")
        out["models"][f"u only, lambda {lam:g}"] = loco(adv, c, inputs, windows, None, lam)
        for n_pc in a.components:
            out["models"][f"u x {n_pc} PCs of the student's inputs, lambda {lam:g}"] = loco(adv, c, inputs, windows, n_pc, lam)
            out["models"][f"u x {n_pc} PCs of qpos, qvel and the soil under the feet (privileged), lambda {lam:g}"] = \
                loco(adv, c, state, windows, n_pc, lam)
    if a.mlp_epochs > 0:
        for n_pc in a.components:
            out["models"][f"network: u and {n_pc} PCs of the student's inputs"] = loco_mlp(
                adv, c, inputs, windows, n_pc, a.mlp_epochs)
            out["models"][f"network: u and {n_pc} PCs of qpos, qvel and the soil under the feet (privileged)"] = loco_mlp(
                adv, c, state, windows, n_pc, a.mlp_epochs)
    write_json(a.out / "action_value.json", out)
    for k, v in out["models"].items():
        print(f"{k:90s} pick {v['pick_fraction_of_best_mean']:.3f}  rank corr {v['rank_correlation_within_state']:.3f}",
              flush=True)
    print({k: out[k] for k in ("reference_picks", "rank_correlation_with_closeness_to_the_plan", "trial_failed_fraction")})


if __name__ == "__main__":
    main()
