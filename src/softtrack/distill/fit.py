"""The student's fit: regress the residual's bounded correction on the planner's labels.

The loss is in the bounded action space: the mean squared difference between the residual's
correction (0.25 tanh(base) + leg_mask 0.75 tanh(extra), policy/residual.py) and the planner's
correction (1.0 tanh(u) on the twelve leg actions, zero elsewhere), over the 29 actions. Each fit
starts from the teacher itself (output layers at zero), on every label aggregated so far (DAgger),
with one seeded generator for the initialisation and the batches, so a fit repeats bit for bit.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from softtrack.errors import RunError
from softtrack.policy.residual import ResidualActor


def loss_fn(actor: ResidualActor, inputs: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    return ((actor.correction(inputs) - labels) ** 2).mean()


def evaluate_loss(actor: ResidualActor, inputs: np.ndarray, labels: np.ndarray) -> dict:
    """Loss, the zero correction's loss (the teacher alone) and R^2 of the leg corrections on a set."""
    if len(inputs) == 0:
        return {"loss": None, "zero_loss": None, "r2_legs": None, "labels": 0}
    with torch.no_grad():
        x, y = torch.from_numpy(inputs), torch.from_numpy(labels)
        pred = actor.correction(x)
        legs = actor.leg_mask > 0
        res = ((pred - y)[:, legs] ** 2).sum()
        tot = ((y[:, legs] - y[:, legs].mean(0)) ** 2).sum()
        return {"loss": float(((pred - y) ** 2).mean()), "zero_loss": float((y ** 2).mean()),
                "r2_legs": float(1 - res / tot) if tot > 0 else None, "labels": int(len(inputs))}


def fit(actor: ResidualActor, inputs: np.ndarray, labels: np.ndarray, held_in: np.ndarray, held_out: np.ndarray,
        epochs: int, batch: int, lr: float, weight_decay: float, seed: int, progress=None,
        select: str = "last") -> dict:
    """Adam over ``epochs`` passes of the held-in rows; returns the loss curve (per epoch, held-in and
    held-out) and the wall time. ``select``: keep the weights of the last epoch, or (``best-heldout``)
    those of the epoch with the lowest held-out loss (early stopping on the held-out training windows).
    Non-finite losses stop the fit naming the epoch."""
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    x_in, y_in = torch.from_numpy(inputs[held_in]), torch.from_numpy(labels[held_in])
    opt = torch.optim.AdamW(actor.residual_parameters(), lr=lr, weight_decay=weight_decay)
    curve = []
    t0 = time.perf_counter()
    actor.train()
    best = (float("inf"), 0, None)
    for epoch in range(epochs):
        order = torch.randperm(len(x_in), generator=gen)
        total = 0.0
        for start in range(0, len(order), batch):
            idx = order[start:start + batch]
            loss = loss_fn(actor, x_in[idx], y_in[idx])
            if not torch.isfinite(loss):
                raise RunError(f"non-finite distillation loss at epoch {epoch + 1}, rows {start}-{start + len(idx)}")
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        actor.eval()
        out = evaluate_loss(actor, inputs[held_out], labels[held_out])
        actor.train()
        curve.append({"epoch": epoch + 1, "train_loss": total / max(len(order), 1), "heldout_loss": out["loss"],
                      "heldout_r2_legs": out["r2_legs"]})
        if progress:
            progress(curve[-1])
        if select == "best-heldout" and out["loss"] is not None and out["loss"] < best[0]:
            best = (out["loss"], epoch + 1, [p.detach().clone() for p in actor.residual_parameters()])
    actor.eval()
    kept = epochs
    if select == "best-heldout" and best[2] is not None:
        with torch.no_grad():
            for p, b in zip(actor.residual_parameters(), best[2]):
                p.copy_(b)
        kept = best[1]
    return {"curve": curve, "fit_s": time.perf_counter() - t0, "select": select, "kept_epoch": kept,
            "held_in_labels": int(held_in.sum()),
            "held_out_labels": int(held_out.sum()), "train": evaluate_loss(actor, inputs[held_in], labels[held_in]),
            "heldout": evaluate_loss(actor, inputs[held_out], labels[held_out])}
