"""Are the student's inputs the limit? Refit a distillation run's labels with other inputs
(docs/journal/2026-12-21-distillation.md).

    .venv/bin/python experiments/distill_inputs.py runs/distill-v2 docs/data/distill_inputs_2026-12-21.json
    .venv/bin/python experiments/distill_inputs.py runs/distill-v2 OUT.json --family mud --round 0

From the label files of a `softtrack distill` run (every round), the same bounded two-branch network
and fit as `softtrack distill` (distill/fit.py: AdamW, the held-out windows apart) is fitted with
(a) the student's 967 inputs, (b) those plus the terrain family as a one-hot (privileged: the student
does not know the soil it stands on), (c) the 967 with the previous-action history zeroed (in round 0 the
planner acts, so its last correction sits in the previous action: a leak of the label), (d) only the
labels of rounds >= 1 (the student's own states). Each fit keeps its best held-out epoch (early stopping).
Printed and written: held-out loss, the teacher's held-out loss (zero correction) and held-out R^2 of the
leg corrections per variant. Label sets that record the candidate inputs (distill/labels.py EXTRA_INPUTS,
since 2026-12-21) add: (e) + the teacher's 154-value observation (the reference joint command and
orientation: the student reads only the teacher's mean), (f) + the reference's next 0.5 s, (g) both,
(h) both with every previous action zeroed (no leak of the label), (i) + the simulator's state
(privileged: what the planner plans from). Beside each network fit, the held-out R^2 of a ridge
regression on the same inputs (a linear student).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from torch import nn

from softtrack.distill.fit import fit
from softtrack.distill.labels import EXTRA_INPUTS
from softtrack.env.observations import ACTOR_SIZE, history_term_slice
from softtrack.policy.residual import BASE_BOUND, EXTRA_BOUND, branch
from softtrack.robot import G1Spec
from softtrack.teacher import OBS_SLICES


class Student(nn.Module):
    """The residual's two bounded branches over n_in inputs (no teacher inside: corrections only)."""

    def __init__(self, n_in: int, seed: int):
        super().__init__()
        torch.manual_seed(seed)
        self.base, self.extra = branch(n_in), branch(n_in)
        for b in (self.base, self.extra):
            nn.init.zeros_(b[-1].weight)
            nn.init.zeros_(b[-1].bias)
        self.register_buffer("leg_mask", torch.tensor(G1Spec().leg_mask, dtype=torch.float32))

    def residual_parameters(self):
        return list(self.parameters())

    def correction(self, x):
        return BASE_BOUND * torch.tanh(self.base(x)) + self.leg_mask * EXTRA_BOUND * torch.tanh(self.extra(x))


def ridge_r2_legs(x: np.ndarray, y: np.ndarray, held_in: np.ndarray, held_out: np.ndarray, lam: float = 100.0):
    """Held-out R^2 of the leg corrections of a ridge regression on standardised inputs (a linear student,
    the same R^2 as distill/fit.evaluate_loss): does a model with few effective weights generalise where
    the 290,000-weight network does not?"""
    legs = np.array(G1Spec().leg_mask) > 0
    mu, sd = x[held_in].mean(0), x[held_in].std(0) + 1e-3
    g = np.concatenate([(x - mu) / sd, np.ones((len(x), 1))], 1).astype(np.float64)
    a, b = g[held_in], y[held_in][:, legs]
    w = np.linalg.solve(a.T @ a + lam * np.eye(a.shape[1]), a.T @ b)
    yo = y[held_out][:, legs]
    return float(1 - ((g[held_out] @ w - yo) ** 2).sum() / ((yo - yo.mean(0)) ** 2).sum())


def load(run: Path, family: str | None = None, round_: int | None = None):
    """Every label chunk of the run (or of one family / round); the candidate inputs are kept where
    every chunk read has them."""
    state = json.loads((run / "distill.json").read_text())
    plan = json.loads((run / "plan.json").read_text())
    rows = []
    for r in state["rounds"]:
        if round_ is not None and r["round"] != round_:
            continue
        for c in r["chunks"]:
            if family is not None and c["family"] != family:
                continue
            with np.load(run / c["dir"] / "labels.npz") as z:
                rows.append({"inputs": z["inputs"], "label": z["label"], "clip": z["clip"],
                             "family": np.full(len(z["label"]), c["family"]), "round": np.full(len(z["label"]), r["round"]),
                             **{k: z[k] for k in EXTRA_INPUTS if k in z.files}})
    data = {k: np.concatenate([x[k] for x in rows]) for k in rows[0] if all(k in x for x in rows)}
    return data, plan["options"]


def main(argv=None) -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="a softtrack distill run directory")
    ap.add_argument("out", type=Path, help="JSON file to write")
    ap.add_argument("--family", help="only this family's labels (e.g. mud)")
    ap.add_argument("--round", type=int, help="only this round's labels")
    a = ap.parse_args(argv)
    run, out = a.run, a.out
    data, opt = load(run, a.family, a.round)
    held = np.isin(np.array([n.split("@")[0] for n in data["clip"]]), opt["holdout"])
    fams = sorted(set(data["family"]))
    onehot = (data["family"][:, None] == np.array(fams)[None, :]).astype(np.float32)
    no_prev = data["inputs"].copy()
    no_prev[:, history_term_slice("prev_action")] = 0.0
    variants = {"student inputs (967)": (data["inputs"], np.ones(len(held), bool)),
                "+ terrain family one-hot (privileged)": (np.concatenate([data["inputs"], onehot], 1), np.ones(len(held), bool)),
                "previous actions zeroed": (no_prev, np.ones(len(held), bool)),
                "rounds >= 1 only (the student's states)": (data["inputs"], data["round"] >= 1)}
    if all(k in data for k in EXTRA_INPUTS[:3]):  # label sets recorded since 2026-12-21 carry the candidates
        every = np.ones(len(held), bool)
        ref, obs = data["reference_ahead"], data["teacher_obs"]
        obs_no_prev = obs.copy()
        obs_no_prev[:, OBS_SLICES["actions"]] = 0.0
        state = data["state"][:, 2:]  # qpos without the world x, y; qvel
        variants.update({
            "+ the teacher's observation (154)": (np.concatenate([data["inputs"], obs], 1), every),
            "+ the reference's next 0.5 s (105)": (np.concatenate([data["inputs"], ref], 1), every),
            "+ teacher's observation and reference ahead": (np.concatenate([data["inputs"], obs, ref], 1), every),
            "previous actions zeroed, + observation and reference ahead":
                (np.concatenate([no_prev, obs_no_prev, ref], 1), every),
            "+ the simulator's state (privileged)": (np.concatenate([data["inputs"], state], 1), every)})
    if "soil_under_feet" in data:  # recorded since 2026-12-21 12:00 UTC
        soil = data["soil_under_feet"]
        variants.update({
            "+ the soil under the feet (privileged)": (np.concatenate([data["inputs"], soil], 1), np.ones(len(held), bool)),
            "+ the simulator's state and the soil under the feet (privileged)":
                (np.concatenate([data["inputs"], data["state"][:, 2:], soil], 1), np.ones(len(held), bool))})
    res = {"run": str(run), "only_family": a.family, "only_round": a.round,
           "labels": int(len(held)), "held_out_labels": int(held.sum()), "families": fams,
           "fit": {k: opt[k] for k in ("epochs", "batch", "lr", "weight_decay", "seed")}, "variants": {}}
    for name, (x, use) in variants.items():
        if not (use & held).any() or not (use & ~held).any():
            continue
        m = Student(x.shape[1], opt["seed"])
        f = fit(m, x[use], data["label"][use], ~held[use], held[use], opt["epochs"], opt["batch"], opt["lr"],
                opt["weight_decay"], opt["seed"], select="best-heldout")
        res["variants"][name] = {"inputs": int(x.shape[1]), "held_in": f["held_in_labels"], "held_out": f["held_out_labels"],
                                 **{f"heldout_{k}": v for k, v in f["heldout"].items() if k != "labels"},
                                 "train_loss": f["train"]["loss"], "fit_s": f["fit_s"], "kept_epoch": f["kept_epoch"],
                                 "ridge_r2_legs": ridge_r2_legs(x[use], data["label"][use], ~held[use], held[use])}
        v = res["variants"][name]
        print(f"{name:42s} inputs {x.shape[1]:4d}  held-out loss {v['heldout_loss']:.5f} (teacher "
              f"{v['heldout_zero_loss']:.5f})  R^2 legs {v['heldout_r2_legs']:.3f} (ridge {v['ridge_r2_legs']:.3f})  "
              f"train loss {v['train_loss']:.5f}")
    assert ACTOR_SIZE == data["inputs"].shape[1]
    out.write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
