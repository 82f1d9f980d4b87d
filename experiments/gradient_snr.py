"""How much of a PPO batch's policy gradient is signal: collect rollouts with a checkpoint's policy
and critic (real MuJoCo host, surrogate soil, teacher), then, for several GAE lambdas and batch
sizes, the cosine between the policy gradients of two disjoint groups of environments. Near 0: the
batch's gradient is sampling noise, and Adam's normalised steps random-walk the residual.

    python experiments/gradient_snr.py runs/train/checkpoints/final.pt --envs 16 --rollouts 8 --out snr.json

``--twins``: twin environments (--env.streams twins) with mirrored action noise (--ppo.antithetic); the
groups then split pairs, never twins.

Journal entries:
    docs/journal/2026-12-15-why-training-does-not-learn.md
    docs/journal/2026-12-18-antithetic-twins.md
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

from softtrack.env.tracking_env import EnvConfig
from softtrack.provenance import RunDir, write_json
from softtrack.rl.config import PPOConfig, TrainConfig
from softtrack.rl.ppo import gaussian_log_prob
from softtrack.rl.train import Trainer


def group_gradient(tr: Trainer, flat: dict, adv: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    params = tr.actor.residual_parameters()
    with torch.no_grad():
        tm = tr.actor.teacher_mean(flat["teacher_obs"][mask])
    mean = tm + tr.actor.correction(flat["actor_obs"][mask])
    logp = gaussian_log_prob(flat["actions"][mask], mean, tr.cfg.ppo.action_std)
    g = torch.autograd.grad((adv[mask] * logp).mean(), params, allow_unused=True)
    return torch.cat([(x if x is not None else torch.zeros_like(p)).reshape(-1) for x, p in zip(g, params)])


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", type=Path, help="a checkpoint with its critic (checkpoints/*.pt of softtrack train)")
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--rollouts", type=int, default=8, help="rollouts of 24 steps collected with the frozen policy")
    ap.add_argument("--lambdas", type=float, nargs="+", default=[0.95, 0.8, 0.5, 0.0])
    ap.add_argument("--splits", type=int, default=20, help="random splits of the environments into two groups")
    ap.add_argument("--seed", type=int, default=23)
    ap.add_argument("--twins", action="store_true", help="twin environments with mirrored (antithetic) action noise")
    ap.add_argument("--action-std", type=float, default=PPOConfig().action_std, help="the exploration noise's std")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    env = EnvConfig(families=("ground", "sand", "mud", "mixed_rocks"), streams="twins" if a.twins else "shared")
    with tempfile.TemporaryDirectory() as d:
        cfg = TrainConfig(envs=a.envs, rollouts=1, out=Path(d), env=env, profile="cpu", seed=a.seed, init=a.checkpoint,
                          ppo=replace(PPOConfig(), antithetic=a.twins, action_std=a.action_std))
        tr = Trainer(cfg, RunDir(Path(d), "snr", cfg), progress=False)
        bufs = [tr.collect()[0] for _ in range(a.rollouts)]
    T, N = bufs[0]["rewards"].shape
    rows = []
    g = torch.Generator().manual_seed(a.seed)
    for lam in a.lambdas:
        flats, advs = [], []
        for buf in bufs:
            _, adv, _ = tr.gae(buf, lam)
            flats.append({k: buf[k].reshape(T * N, *buf[k].shape[2:]) for k in ("teacher_obs", "actor_obs", "actions")})
            advs.append(adv.reshape(-1))
        flat = {k: torch.cat([f[k] for f in flats]) for k in flats[0]}
        adv = torch.cat(advs)
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        env_of = torch.arange(N).repeat(T * a.rollouts)
        cos = []
        unit = 2 if a.twins else 1  # twins stay together: the groups split pairs
        for _ in range(a.splits):
            perm = torch.randperm(N // unit, generator=g)
            group = torch.cat([perm[: N // unit // 2] * unit + k for k in range(unit)])
            ga = group_gradient(tr, flat, adv, torch.isin(env_of, group))
            gb = group_gradient(tr, flat, adv, ~torch.isin(env_of, group))
            cos.append(float(ga @ gb / (ga.norm() * gb.norm())))
        # the split the training log uses (PPO.gradient_agreement): environments below N/2 vs the rest
        low = torch.arange(N) < N // 2
        ga = group_gradient(tr, flat, adv, low[env_of])
        gb = group_gradient(tr, flat, adv, ~low[env_of])
        index_cos = float(ga @ gb / (ga.norm() * gb.norm()))
        c = np.array(cos)
        # for equal halves, cos = s / (1 + s) with s the per-half signal-to-noise power ratio; the whole
        # batch has twice the samples, so its ratio is 2s
        s = max(c.mean(), 1e-6) / max(1 - c.mean(), 1e-6)
        rows.append({"lambda": lam, "samples_per_half": int(T * N * a.rollouts / 2), "cosine_mean": float(c.mean()),
                     "cosine_sd": float(c.std()), "batch_snr_power": 2 * s,
                     "index_halves_cosine": index_cos})
        print(f"lambda {lam}: cosine {c.mean():+.3f} +- {c.std():.3f} over {a.splits} splits of "
              f"{T * N * a.rollouts} samples; the training log's index halves: {index_cos:+.3f}")
    out = {"checkpoint": str(a.checkpoint), "envs": N, "rollouts": a.rollouts, "twins": a.twins, "rows": rows}
    write_json(a.out, out)
    return out


if __name__ == "__main__":
    main()
