"""Value checks of every command's options, before anything runs (one table for the package).

Every number must be finite and non-negative; the names below widen or narrow that rule. A
refusal names the option as the command line spells it (``--env.host-threads``) and the fix.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from softtrack.errors import InputError

ALLOW_NEGATIVE = {"teacher_ankle_offset", "x", "y", "collider_margin_m", "collider_margin_voxels"}  # may be < 0
ALLOW_INFINITE = {"episode_time_limit_s"}  # inf: no time limit (whole-reference runs)
POSITIVE = {  # zero is refused too
    "particles_per_voxel",
    "duration", "voxel", "voxels", "iterations", "speed_mps", "hold_s", "soil_segment_s", "depth", "depths", "host_threads",
    "envs", "rollouts", "critic_hidden",
    "checkpoint_every", "torch_threads", "steps_per_rollout", "epochs", "minibatches", "cycles", "mass_kg", "dt",
    "samples_per_clip", "max_evaluations", "closed_loop_s", "cell", "samples_per_shape", "max_iterations",
    "tolerance", "speeds_mps", "drag_speed_mps", "drag_distance_m", "fit_speed_mps", "heldout_speed_mps",
    "actor_lr", "critic_lr", "action_std", "lookahead_s", "load_s", "lift_s", "kp", "force_cap_n", "max_kl",
    "eps", "adv_eps", "replay_mean_tol", "replay_logp_tol", "actor_grad_norm", "critic_grad_norm", "clip",
    "value_clip", "anchor_height_threshold_m", "anchor_height_immediate_m", "anchor_ori_threshold_rad",
    "episode_time_limit_s", "random_proposals", "max_depth_fraction", "drag_depths_fraction",
}
FRACTION = {"zero_start_fraction", "pile_fraction", "max_depth_fraction", "drag_depths_fraction", "gamma", "lam",
            "betas", "critical_fraction"}  # in [0, 1]


def flag(path: str) -> str:
    """The option as the command line spells it; a SoilConfig's fields are flat there (soil/config.py):
    ``env.soil.depth`` is --depth, ``soil.mpm.voxel`` is --voxel, ``soil.mpm.tolerance`` --mpm.tolerance."""
    parts = path.split(".")
    if "soil" in parts[:-1]:
        parts = parts[parts.index("soil") + 1:]
    if parts[-1] == "voxel" and parts[:-1] == ["mpm"]:
        parts = ["voxel"]
    if parts == ["corridor_m"]:
        parts = ["corridor"]
    return "--" + ".".join(parts).replace("_", "-")


def _check_number(path: str, name: str, v) -> None:
    # reward weights (a profile's ``weights``): penalties are negative, so any finite value is allowed
    negative_ok = name in ALLOW_NEGATIVE or ".weights." in f".{path}"
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return
    f = flag(path)
    if isinstance(v, float) and math.isnan(v):
        raise InputError(f"{f} is NaN; give a number")
    if math.isinf(v) and name not in ALLOW_INFINITE:
        raise InputError(f"{f} is infinite; give a finite number")
    if v < 0 and not negative_ok:
        raise InputError(f"{f} {v} is negative; give a value >= 0")
    if v == 0 and name in POSITIVE:
        raise InputError(f"{f} must be positive, got {v}")
    if name in FRACTION and v > 1:
        raise InputError(f"{f} {v} is a fraction; give a value in [0, 1]")


def check_config(cfg, prefix: str = "") -> None:
    """Walk a command's (nested) dataclass config and refuse the first bad value."""
    for fld in dataclasses.fields(cfg):
        v = getattr(cfg, fld.name)
        path = f"{prefix}{fld.name}"
        if dataclasses.is_dataclass(v):
            # a subcommand's config (probe kinds) is flattened onto the command line: no prefix
            check_config(v, "" if fld.name == "probe" else f"{path}.")
            continue
        for item in (v if isinstance(v, (tuple, list)) else (v,)):
            _check_number(path, fld.name, item)
            if isinstance(item, Path) and "\x00" in str(item):
                raise InputError(f"{flag(path)}: not a valid path")
