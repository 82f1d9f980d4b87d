"""Does the policy follow the critic's taste for its own past actions? The critic's input holds the last
ten actions (the history's previous-action term). With GAE lambda < 1 an advantage includes the critic's
values of the next states, so the exploration noise of step t reaches the advantage through the critic's
previous-action inputs, not only through the physics: weight gamma (1 - lambda) sum_m (gamma lambda)^(m-1)
over the ten steps the action stays in the history (0.38 at lambda 0.95, 0 at lambda 1). This script
collects one rollout with a checkpoint's policy and critic, and compares the critic's gradient with
respect to its previous-action inputs (mean over the batch, summed over the ten lags) with the
checkpoint's mean correction, joint by joint.

    python experiments/critic_action_gradient.py runs/train/checkpoints/rollout_00020.pt runs/train/checkpoints/final.pt --out F

Journal entry:
    docs/journal/2026-12-18-twins-restart-together-and-reward-of-a-fall.md
(an experiment script, kept with the entries that use it: run it from the repository root)
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from softtrack.env import observations as O
from softtrack.env.tracking_env import EnvConfig
from softtrack.provenance import RunDir, write_json
from softtrack.rl.config import PPOConfig, TrainConfig
from softtrack.rl.train import Trainer
from softtrack.robot import G1Spec
from softtrack.soil.config import SoilConfig


def leak_weight(gamma: float, lam: float, lags: int = O.HISTORY_LENGTH) -> float:
    return gamma * (1 - lam) * sum((gamma * lam) ** (m - 1) for m in range(1, lags + 1))


def cosine(a: np.ndarray, b: np.ndarray) -> float:
    n = np.linalg.norm(a) * np.linalg.norm(b)
    return float(a @ b / n) if n > 0 else float("nan")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", type=Path, nargs="+", help="checkpoints of softtrack train (with their critic)")
    ap.add_argument("--envs", type=int, default=32)
    ap.add_argument("--steps", type=int, default=48)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    torch.set_num_threads(2)
    names = G1Spec().joint_names
    sl = O.history_term_slice("prev_action")
    env = EnvConfig(soil=SoilConfig(backend="surrogate"), families=("ground", "sand", "mud", "mixed_rocks"))
    ppo = PPOConfig()
    keep = []
    out = {"leak_weight": {str(lam): leak_weight(ppo.gamma, lam) for lam in (1.0, 0.95, 0.8, 0.5)}, "checkpoints": {}}
    for ck in a.checkpoint:
        with tempfile.TemporaryDirectory() as d:
            cfg = TrainConfig(envs=a.envs, rollouts=1, out=Path(d), env=env, profile="cpu", seed=a.seed, init=ck,
                              ppo=replace(ppo, steps_per_rollout=a.steps))
            tr = Trainer(cfg, RunDir(Path(d), "critic-gradient", cfg), progress=False)
            buf, _ = tr.collect()
            obs = buf["critic_obs"].reshape(-1, buf["critic_obs"].shape[-1]).clone().requires_grad_(True)
            grad = torch.autograd.grad(tr.critic(obs).sum(), obs)[0].mean(0).numpy()
            with torch.no_grad():  # the residual's own output for the stored observations
                corr = tr.actor.correction(buf["actor_obs"]).reshape(-1, 29).numpy().mean(0)
        per_lag = grad[sl].reshape(O.HISTORY_LENGTH, 29)
        summed = per_lag.sum(0)
        # what reaches step t's advantage at the training's lambda: lag m (1 = newest) weighs g (1-l) (g l)^(m-1)
        w = np.array([ppo.gamma * (1 - ppo.lam) * (ppo.gamma * ppo.lam) ** (m - 1) for m in range(O.HISTORY_LENGTH, 0, -1)])
        leak = (w[:, None] * per_lag).sum(0)
        row = {"dV_dprev_action_summed_norm": float(np.linalg.norm(summed)),
               "dV_dprev_action_newest_norm": float(np.linalg.norm(per_lag[-1])),
               "advantage_leak_per_unit_action_norm": float(np.linalg.norm(leak)),
               "cosine_leak_correction": cosine(leak, corr),
               "mean_correction_norm": float(np.linalg.norm(corr)),
               "cosine_all_joints": cosine(summed, corr), "cosine_legs": cosine(summed[:12], corr[:12]),
               "joints": {names[j]: {"dV_dprev_action_summed": round(float(summed[j]), 4),
                                     "mean_correction": round(float(corr[j]), 4)}
                          for j in np.argsort(-np.abs(summed))[:8]}}
        out["checkpoints"][str(ck)] = row
        keep.append((summed, corr))
        print(f"{ck}: |dV/d previous actions| {row['dV_dprev_action_summed_norm']:.3f}, mean correction "
              f"{row['mean_correction_norm']:.3f}, cosine {row['cosine_all_joints']:+.2f} (legs {row['cosine_legs']:+.2f}); "
              f"at lambda {ppo.lam}: {row['advantage_leak_per_unit_action_norm']:.3f} per unit action, cosine "
              f"{row['cosine_leak_correction']:+.2f}")
    if len(a.checkpoint) > 1:  # does the critic's early preference predict where the policy went?
        first, last = keep[0][0], keep[-1][1]
        out["first_critic_vs_last_correction"] = {"cosine_all_joints": cosine(first, last),
                                                  "cosine_legs": cosine(first[:12], last[:12])}
        print(f"critic gradient of {a.checkpoint[0]} vs mean correction of {a.checkpoint[-1]}: cosine "
              f"{cosine(first, last):+.2f} (legs {cosine(first[:12], last[:12]):+.2f})")
    write_json(a.out, out)
    return out


if __name__ == "__main__":
    main()
