"""Observation groups of the residual learner, report section 6.

Actor (967 values, no running normalisation):
  0:930    history, term-major, oldest sample first within each term:
             gravity direction in the pelvis frame (3 x 10), pelvis angular velocity (3 x 10),
             joint position minus default (29 x 10), joint velocity (29 x 10),
             previous action (29 x 10)
  930:959  the teacher's mean action for this step (29)
  959:967  the eight kinematic feedback values (`feedback_features`)
  Proprioception (the history) and the teacher mean are clipped to +-10 before concatenation.

Teacher: its own 154 values (softtrack.teacher).

Critic: noiseless privileged state and reference features, layout in ``CRITIC_LAYOUT``.

Observation corruption (section 6): additive uniform noise on gravity, angular velocity, joint
position and joint velocity, applied to one measurement per step that both the history and the
teacher's input see, and on the six anchor-orientation components of the teacher's (tokenizer's)
input; previous actions, the feedback group and the critic are never corrupted. Training and
evaluation draw it the same way (``draw_noise``); evaluation keeps it on by default, as the report's
recorded evaluation configuration did.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from softtrack.motion.library import FUTURE_FRAMES  # ten reference frames 0.1 s apart (one definition)
from softtrack.rotations import quat_apply_inverse, yaw_of

HISTORY_LENGTH = 10
HISTORY_TERMS = (("gravity", 3), ("base_ang_vel", 3), ("joint_pos", 29), ("joint_vel", 29), ("prev_action", 29))
HISTORY_SIZE = HISTORY_LENGTH * sum(d for _, d in HISTORY_TERMS)  # 930
FEEDBACK_SIZE = 8
ACTOR_SIZE = HISTORY_SIZE + 29 + FEEDBACK_SIZE  # 967
PROPRIO_CLIP = 10.0

# feedback clips and scales (section 6)
FEEDBACK_XY_CLIP_M = 1.0
FEEDBACK_VEL_CLIP = 3.0
FEEDBACK_Z_CLIP_M = 0.6

N_TRACKED = 14


def history_term_slice(term: str) -> slice:
    """Where one history term (all ten lags, oldest first) sits in the flat history, which opens both the
    actor's and the critic's input."""
    start = 0
    for name, dim in HISTORY_TERMS:
        if name == term:
            return slice(start, start + HISTORY_LENGTH * dim)
        start += HISTORY_LENGTH * dim
    raise KeyError(f"no history term {term!r}; one of {', '.join(n for n, _ in HISTORY_TERMS)}")


# critic layout: (name, size). Everything is noiseless simulator state.
CRITIC_LAYOUT = (
    ("history", HISTORY_SIZE),            # the actor history without corruption
    ("feedback", FEEDBACK_SIZE),          # the actor's eight progress values
    ("root_height", 1),                   # pelvis z
    ("root_lin_vel_heading", 3),          # pelvis velocity in the robot heading frame
    ("anchor_ori_error", 6),              # first two columns of R(robot pelvis^-1 reference pelvis)
    ("body_pos_local", 3 * N_TRACKED),    # tracked bodies in the robot anchor frame
    ("ref_body_pos_local", 3 * N_TRACKED),  # reference tracked bodies in the reference anchor frame
    ("body_lin_vel_heading", 3 * N_TRACKED),  # tracked body velocities, robot heading frame
    ("ref_body_lin_vel_heading", 3 * N_TRACKED),  # reference body velocities, reference heading frame
    ("reference_command", 58),            # reference joint positions and velocities at this frame
    ("future_joint_pos", 29 * FUTURE_FRAMES),  # ten future frames 0.1 s apart
    ("future_anchor_pos_heading", 3 * FUTURE_FRAMES),  # future reference pelvis relative to the robot
    ("foot_material_force", 2),           # soil force on the two ankle-roll links / 100 N
)
CRITIC_SIZE = sum(s for _, s in CRITIC_LAYOUT)


def slices(layout) -> dict[str, slice]:
    out, k = {}, 0
    for name, size in layout:
        out[name] = slice(k, k + size)
        k += size
    return out


CRITIC_SLICES = slices(CRITIC_LAYOUT)


@dataclass(frozen=True)
class ObservationNoise:
    """Additive uniform half-widths (section 6); previous actions and feedback have none."""
    gravity: float = 0.05
    base_ang_vel: float = 0.2
    """rad/s"""
    joint_pos: float = 0.01
    """rad"""
    joint_vel: float = 0.5
    """rad/s"""
    anchor_ori: float = 0.05
    """per component of the teacher's six anchor-orientation values (the tokenizer's orientation terms)"""


NOISE_TERMS = (("gravity", 3), ("base_ang_vel", 3), ("joint_pos", 29), ("joint_vel", 29), ("anchor_ori", 6))


def draw_noise(noise: ObservationNoise, rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    """One step's additive noise for n environments, every term drawn in NOISE_TERMS order."""
    return {name: rng.uniform(-getattr(noise, name), getattr(noise, name), size=(n, d)) for name, d in NOISE_TERMS}


def gravity_in_body(quat: np.ndarray) -> np.ndarray:
    """Unit gravity direction (0, 0, -1) expressed in the body frame (N, 3)."""
    g = np.zeros((*quat.shape[:-1], 3))
    g[..., 2] = -1.0
    return quat_apply_inverse(quat, g)


def heading_rotate_inverse(yaw: np.ndarray, v: np.ndarray) -> np.ndarray:
    """World vectors (..., 3) or (..., 2) expressed in the heading (yaw-only) frame; yaw (N,) broadcast on v's leading axis."""
    c, s = np.cos(yaw), np.sin(yaw)
    while c.ndim < v.ndim - 1:
        c, s = c[..., None], s[..., None]
    out = v.copy()
    out[..., 0] = c * v[..., 0] + s * v[..., 1]
    out[..., 1] = -s * v[..., 0] + c * v[..., 1]
    return out


def feedback_features(root_pos, root_quat, root_vel, ref_pos, ref_vel) -> np.ndarray:
    """The eight kinematic progress values (section 6), in the robot's heading frame:
    XY reference-position error clipped +-1 m; reference and measured XY velocity clipped +-3 m/s
    and /3; Z reference-position error clipped +-0.6 m and /0.6; measured vertical velocity
    clipped +-3 m/s and /3. Error = reference - robot."""
    yaw = yaw_of(root_quat)
    err = heading_rotate_inverse(yaw, ref_pos - root_pos)
    ref_v = heading_rotate_inverse(yaw, ref_vel)
    v = heading_rotate_inverse(yaw, root_vel)
    c = FEEDBACK_VEL_CLIP
    return np.concatenate([
        np.clip(err[:, :2], -FEEDBACK_XY_CLIP_M, FEEDBACK_XY_CLIP_M),
        np.clip(ref_v[:, :2], -c, c) / c,
        np.clip(v[:, :2], -c, c) / c,
        np.clip(err[:, 2:3], -FEEDBACK_Z_CLIP_M, FEEDBACK_Z_CLIP_M) / FEEDBACK_Z_CLIP_M,
        np.clip(v[:, 2:3], -c, c) / c,
    ], axis=1)


class History:
    """Ten-sample history per term for N environments; a reset fills all samples with the first one."""

    def __init__(self, n: int):
        self.n = n
        self.terms = {name: np.zeros((n, HISTORY_LENGTH, d)) for name, d in HISTORY_TERMS}
        self.fresh = np.ones(n, bool)

    def reset(self, env_ids) -> None:
        self.fresh[env_ids] = True

    def push(self, sample: dict[str, np.ndarray]) -> None:
        fresh = self.fresh
        for name, buf in self.terms.items():
            x = sample[name]
            buf[:, :-1] = buf[:, 1:]
            buf[:, -1] = x
            if fresh.any():
                buf[fresh] = x[fresh][:, None, :]
        self.fresh[:] = False

    def flat(self) -> np.ndarray:
        """(N, 930), term-major, oldest first, clipped +-10."""
        out = np.concatenate([b.reshape(self.n, -1) for b in self.terms.values()], axis=1)
        return np.clip(out, -PROPRIO_CLIP, PROPRIO_CLIP)

    def state(self) -> dict:
        return {"terms": {k: v.copy() for k, v in self.terms.items()}, "fresh": self.fresh.copy()}

    def load_state(self, s: dict) -> None:
        for k, v in s["terms"].items():
            self.terms[k][:] = v
        self.fresh[:] = s["fresh"]


def actor_observation(history_flat: np.ndarray, teacher_mean: np.ndarray, feedback: np.ndarray) -> np.ndarray:
    """The 967 actor values: history (already clipped), teacher mean clipped +-10, feedback."""
    return np.concatenate([history_flat, np.clip(teacher_mean, -PROPRIO_CLIP, PROPRIO_CLIP), feedback],
                          axis=1).astype(np.float32)


def corrupt(sample: dict[str, np.ndarray], noise: ObservationNoise | None,
            rng: np.random.Generator | list[np.random.Generator]) -> dict:
    """A corrupted copy of a proprioceptive sample (gravity, base_ang_vel, joint_pos, joint_vel); its
    ``anchor_ori`` entry is the noise to add to the teacher's six anchor-orientation values (zeros
    without noise). ``rng``: one generator for all rows, or one per row (per-environment streams)."""
    n = len(sample["gravity"])
    if noise is None:
        return {**sample, "anchor_ori": np.zeros((n, 6))}
    if isinstance(rng, list):
        rows = [draw_noise(noise, r, 1) for r in rng]
        d = {name: np.concatenate([row[name] for row in rows]) for name, _ in NOISE_TERMS}
    else:
        d = draw_noise(noise, rng, n)
    out = dict(sample)
    for name in ("gravity", "base_ang_vel", "joint_pos", "joint_vel"):
        out[name] = sample[name] + d[name]
    out["anchor_ori"] = d["anchor_ori"]
    return out
