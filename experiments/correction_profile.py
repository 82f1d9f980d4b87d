"""What a trained residual's correction is made of: collect one rollout with a checkpoint's policy (real
MuJoCo host, surrogate soil, the teacher, the training's action noise), then report how much of the
correction is one constant offset (the share of its mean square that the per-joint mean explains), the
joints with the largest constant parts, and whether the correction follows the previous step's
exploration noise (regression slope).

    python experiments/correction_profile.py runs/train/checkpoints/final.pt --out profile.json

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

from softtrack.env.tracking_env import EnvConfig
from softtrack.provenance import RunDir, write_json
from softtrack.rl.config import PPOConfig, TrainConfig
from softtrack.rl.train import Trainer
from softtrack.robot import G1Spec
from softtrack.soil.config import SoilConfig


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", type=Path, nargs="+", help="checkpoints of softtrack train (checkpoints/*.pt)")
    ap.add_argument("--envs", type=int, default=32)
    ap.add_argument("--steps", type=int, default=48, help="control steps collected per checkpoint")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    names = G1Spec().joint_names
    env = EnvConfig(soil=SoilConfig(backend="surrogate"), families=("ground", "sand", "mud", "mixed_rocks"))
    out = {"envs": a.envs, "steps": a.steps, "seed": a.seed, "checkpoints": {}}
    for ck in a.checkpoint:
        with tempfile.TemporaryDirectory() as d:
            cfg = TrainConfig(envs=a.envs, rollouts=1, out=Path(d), env=env, profile="cpu", seed=a.seed, init=ck,
                              ppo=replace(PPOConfig(), steps_per_rollout=a.steps))
            tr = Trainer(cfg, RunDir(Path(d), "profile", cfg), progress=False)
            buf, _ = tr.collect()
            with torch.no_grad():  # the residual's own output for the stored observations
                corr_tn = tr.actor.correction(buf["actor_obs"]).numpy()
        corr = corr_tn.reshape(-1, 29)
        noise = (buf["actions"] - buf["mean"]).numpy()
        same_episode = (buf["done"].numpy()[:-1] == 0)[..., None].repeat(29, -1)
        c_next = corr_tn[1:][same_episode]
        e_prev = noise[:-1][same_episode]
        ms = float((corr ** 2).mean(0).sum())
        mean = corr.mean(0)
        row = {"rms_correction": float(np.sqrt((corr ** 2).mean())),
               "constant_share": float((mean ** 2).sum() / ms) if ms > 0 else None,
               "largest_constant_parts": {names[j]: round(float(mean[j]), 4) for j in np.argsort(-np.abs(mean))[:8]},
               "slope_on_previous_noise": float((c_next * e_prev).sum() / (e_prev * e_prev).sum())}
        out["checkpoints"][str(ck)] = row
        share = "n/a" if row["constant_share"] is None else f"{row['constant_share']:.0%}"
        print(f"{ck}: rms correction {row['rms_correction']:.4f}, constant share {share}, slope on the previous "
              f"noise {row['slope_on_previous_noise']:+.4f}; " + ", ".join(f"{k} {v:+.3f}" for k, v in
                                                                         list(row["largest_constant_parts"].items())[:5]))
    write_json(a.out, out)
    return out


if __name__ == "__main__":
    main()
