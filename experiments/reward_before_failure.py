"""The reward of the steps just before a failure: the starting policy (the teacher, plus the training's
action noise) on surrogate soil, per-step reward and weighted terms k steps before each task failure,
against the mean step. With no terminal penalty (report section 7) a negative reward there means that a
fall which ends sooner has the higher return: the incentive --env.rewards.nonnegative-total removes.

    python experiments/reward_before_failure.py --envs 32 --steps 250 --out prefail.json

Journal entry:
    docs/journal/2026-12-18-twins-restart-together-and-reward-of-a-fall.md
(an experiment script, kept with the entries that use it: run it from the repository root)
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import torch

from softtrack.env.tracking_env import EnvConfig
from softtrack.provenance import RunDir, write_json
from softtrack.rl.config import PPOConfig, TrainConfig
from softtrack.rl.train import Trainer
from softtrack.soil.config import SoilConfig

LAGS = (0, 1, 2, 3, 5, 8, 10, 15, 20, 30, 40)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=32)
    ap.add_argument("--steps", type=int, default=250, help="control steps (50 Hz)")
    ap.add_argument("--families", nargs="+", default=["sand", "mud", "mixed_rocks"])
    ap.add_argument("--action-std", type=float, default=PPOConfig().action_std, help="noise on the teacher's mean")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    rng = np.random.default_rng(a.seed)
    env_cfg = EnvConfig(soil=SoilConfig(backend="surrogate"), families=tuple(a.families))
    with tempfile.TemporaryDirectory() as d:
        cfg = TrainConfig(envs=a.envs, rollouts=1, out=Path(d), env=env_cfg, profile="cpu", seed=a.seed)
        env = Trainer(cfg, RunDir(Path(d), "prefail", cfg), progress=False).env
        rewards, failed, ended, terms = [], [], [], []
        for _ in range(a.steps):
            act = env.obs["teacher_mean"].astype(np.float64) + a.action_std * rng.standard_normal((a.envs, 29))
            r = env.step(act)
            rewards.append(r.reward)
            failed.append(r.failed)
            ended.append(r.failed | r.reference_end | r.truncated)
            terms.append({k: v.copy() for k, v in r.terms.items()})
    R, F, D = np.array(rewards), np.array(failed), np.array(ended)
    rows = []
    for k in LAGS:
        v, tv = [], {}
        for t, n in zip(*np.nonzero(F)):
            if t - k < 0 or (k > 0 and D[t - k:t, n].any()):  # the same episode k steps earlier
                continue
            v.append(float(R[t - k, n]))
            for name, x in terms[t - k].items():
                tv.setdefault(name, []).append(float(x[n]))
        if v:
            rows.append({"steps_before_failure": k, "failures": len(v), "mean_reward": float(np.mean(v)),
                         "negative_fraction": float(np.mean(np.array(v) < 0)),
                         "mean_weighted_terms": {nm: float(np.mean(x)) for nm, x in tv.items()}})
            print(f"{k:2d} steps before a failure: mean reward {np.mean(v):+.4f} over {len(v)} failures, "
                  f"{np.mean(np.array(v) < 0):.0%} negative")
    out = {"families": a.families, "envs": a.envs, "steps": a.steps, "action_std": a.action_std, "seed": a.seed,
           "failures": int(F.sum()), "mean_reward_per_step": float(R.mean()),
           "negative_step_fraction": float((R < 0).mean()), "before_failure": rows}
    print(f"{int(F.sum())} failures; mean reward per step {R.mean():+.4f}, {(R < 0).mean():.1%} of steps negative")
    write_json(a.out, out)
    return out


if __name__ == "__main__":
    main()
