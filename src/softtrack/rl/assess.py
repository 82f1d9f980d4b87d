"""Mean-action rollouts of a checkpoint in the training environment (learning checks, probes).

Unlike `softtrack evaluate` (clips from time zero, the evaluation protocol), this measures what
PPO optimises: the tracking part of the section-7 reward, the root error and the failures, with
reset noise off and a fixed seed, so two checkpoints are compared on identical starts. Observation
corruption stays on by default, as in evaluation (section 6), drawn from the same seed for both.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from softtrack.env.tracking_env import EnvConfig, TrackingEnv
from softtrack.rl.errors import TrainInputError

TRACKING_TERMS = ("tracking_anchor_pos", "tracking_anchor_ori", "tracking_relative_body_pos",
                  "tracking_relative_body_ori", "tracking_body_linvel", "tracking_body_angvel", "tracking_vr_5point_local",
                  "tracking_pelvis_xy_vel")


def assess_checkpoint(checkpoint: Path, env_cfg: EnvConfig, n_envs: int, steps: int, seed: int = 0,
                      obs_noise: bool = True) -> dict:
    from softtrack.policy.checkpoint import build_actor, load_checkpoint
    from softtrack.policy.teachers import load_teacher, windows_teacher

    ck = load_checkpoint(checkpoint)
    teacher = load_teacher(ck.get("teacher"))  # checkpoints before teachers were selectable: the default
    if teacher.sha256 != ck["teacher_sha256"]:
        raise TrainInputError(f"{checkpoint}: trained over teacher file {ck['teacher_sha256'][:12]}, not {teacher.name}'s")
    actor = build_actor(teacher.torch_module(), ck["teacher_ankle_offset"])
    actor.load_residual(ck["residual"])
    env_cfg = replace(env_cfg, obs_noise=obs_noise, reset_noise=False)
    from softtrack.motion.library import resolve_clips

    env = TrackingEnv(env_cfg, n_envs, lambda o: actor.teacher_mean(torch.from_numpy(o)).numpy(), seed=seed,
                      clips=resolve_clips(env_cfg.clips, windows_teacher(teacher, ck.get("teacher"))), drive=teacher.drive,
                      teacher_view=teacher.observer(n_envs))
    tracking, root_sq, failures, steps_done = 0.0, 0.0, 0, 0
    for _ in range(steps):
        o = env.obs
        with torch.no_grad():
            mean = torch.from_numpy(o["teacher_mean"]) + actor.correction(torch.from_numpy(o["actor"]))
        r = env.step(mean.numpy().astype(np.float64))
        tracking += float(sum(r.terms[k].sum() for k in TRACKING_TERMS))
        root_sq += float(r.root_error_sq.sum())
        failures += int(r.failed.sum())
        steps_done += n_envs
    return {"checkpoint": str(checkpoint), "tracking_reward_per_step": tracking / steps_done,
            "root_rmse_m": float(np.sqrt(root_sq / steps_done)), "failures": failures, "transitions": steps_done}
