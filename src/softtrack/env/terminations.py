"""Episode ends, report section 8, as small vectorised functions over N environments.

Three kinds are kept apart end to end (report section 8): task failure (terminated, no bootstrap),
reference end (``time_out``, no bootstrap) and the episode time limit (truncated). A
simultaneous failure wins.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from softtrack.rotations import quat_error_angle

FAILURE_CRITERIA = ("anchor_pos", "anchor_ori_full", "tile_boundary")


@dataclass(frozen=True)
class TerminationConfig:
    anchor_height_threshold_m: float = 0.30
    """Pelvis/reference height error that must persist to fail."""
    anchor_height_sustain_s: float = 0.30
    """How long the height error must stay above the threshold."""
    anchor_height_grace_s: float = 0.20
    """Episode age before the sustained height rule starts counting."""
    anchor_height_immediate_m: float = 0.60
    """Height error that fails at once (as does a non-finite position)."""
    anchor_ori_threshold_rad: float = 0.8
    """Full relative orientation error angle; squared error > 0.64 rad^2."""
    episode_time_limit_s: float = 10.0
    """Control horizon (500 steps at 50 Hz): truncation, not failure."""


def anchor_height_error(robot_pos: np.ndarray, ref_pos: np.ndarray) -> np.ndarray:
    return np.abs(robot_pos[..., 2] - ref_pos[..., 2])


class AnchorPosTermination:
    """|pelvis z - reference z| > 0.30 m sustained 0.30 s after a 0.20 s grace; > 0.60 m or non-finite at once."""

    def __init__(self, n_envs: int, cfg: TerminationConfig):
        self.cfg = cfg
        self.over_s = np.zeros(n_envs)

    def reset(self, env_ids) -> None:
        self.over_s[env_ids] = 0.0

    def __call__(self, robot_pos, ref_pos, episode_age_s, dt) -> np.ndarray:
        c = self.cfg
        err = anchor_height_error(robot_pos, ref_pos)
        if not math.isfinite(float(robot_pos.sum())):  # a non-finite coordinate fails at once
            err = np.where(np.isfinite(robot_pos).all(axis=-1), err, np.inf)
        # a sample at age t stands for the interval (t - dt, t]: count it only once that lies past the grace
        counting = (episode_age_s > c.anchor_height_grace_s + 1e-9) & (err > c.anchor_height_threshold_m)
        self.over_s += dt
        self.over_s *= counting
        # small tolerance: 0.30 s is exactly 15 control steps of 0.02 s in floating point
        sustained = self.over_s >= c.anchor_height_sustain_s - 1e-9
        return sustained | ~(err <= c.anchor_height_immediate_m)


def anchor_ori_full(robot_quat, ref_quat, cfg: TerminationConfig) -> np.ndarray:
    """Squared full quaternion error angle > threshold^2 (0.8 rad ~ 45.84 deg).

    Evaluated as |<q1, q2>| / (|q1| |q2|) < cos(threshold / 2), which is the same test
    without an arccos in the 50 Hz loop; NaN fails too.
    """
    dot = (robot_quat * ref_quat).sum(axis=-1)
    norms = (robot_quat * robot_quat).sum(axis=-1) * (ref_quat * ref_quat).sum(axis=-1)
    # |dot| / sqrt(norms) >= cos(theta/2)  <=>  dot^2 >= cos^2(theta/2) * norms (both sides >= 0)
    return ~(dot * dot >= math.cos(cfg.anchor_ori_threshold_rad / 2) ** 2 * norms)


def anchor_ori_error_sq(robot_quat, ref_quat) -> np.ndarray:
    """The squared full orientation error (rad^2) the criterion thresholds."""
    return quat_error_angle(robot_quat, ref_quat) ** 2


def tile_boundary(root_xy: np.ndarray, lower_xy: np.ndarray, upper_xy: np.ndarray) -> np.ndarray:
    """Root XY reaches or crosses the assigned tile's walkable bounds."""
    return np.any((root_xy <= lower_xy) | (root_xy >= upper_xy), axis=-1)


def time_out(ref_frame: np.ndarray, last_frame: np.ndarray) -> np.ndarray:
    """The reference reached its end (reference completion)."""
    return ref_frame >= last_frame


def episode_time_limit(episode_steps: np.ndarray, control_dt: float, cfg: TerminationConfig) -> np.ndarray:
    return episode_steps * control_dt >= cfg.episode_time_limit_s - 1e-9


@dataclass
class EpisodeEnd:
    """Per-environment outcome of one step: failure wins over reference end and time limit."""
    failed: np.ndarray  # bool (N,)
    criteria: dict[str, np.ndarray]  # criterion -> bool (N,)
    reference_end: np.ndarray  # bool, only where not failed
    time_limit: np.ndarray  # bool, only where neither failed nor reference end

    @property
    def done(self) -> np.ndarray:
        return self.failed | self.reference_end | self.time_limit


def resolve(criteria: dict[str, np.ndarray], reference_end: np.ndarray, time_limit: np.ndarray) -> EpisodeEnd:
    failed = np.zeros_like(reference_end, dtype=bool)
    for v in criteria.values():
        failed |= v
    ref_end = reference_end & ~failed
    return EpisodeEnd(failed=failed, criteria=criteria, reference_end=ref_end, time_limit=time_limit & ~failed & ~ref_end)
