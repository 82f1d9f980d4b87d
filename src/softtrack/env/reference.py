"""The reference side of every environment: which clip it tracks, its state at a frame, and the
per-frame reference tables stacked over all environments' clips (computed once per run).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from softtrack.env.tracking_error import in_anchor_frame
from softtrack.hashing import sha256_bytes
from softtrack.host.mujoco_host import RobotState
from softtrack.motion.clip import MotionClip
from softtrack.robot import ANCHOR_BODY, TEACHER_REF_BODY, TRACKED_BODIES
from softtrack.rotations import quat_to_matrix
from softtrack.terrain.families import FAMILIES


def reference_state(clip: MotionClip, frame: int) -> RobotState:
    r = clip.body_index(ANCHOR_BODY)
    return RobotState(
        root_pos=clip.body_pos_w[frame, r][None], root_quat=clip.body_quat_w[frame, r][None],
        root_lin_vel=clip.body_lin_vel_w[frame, r][None], root_ang_vel=clip.body_ang_vel_w[frame, r][None],
        joint_pos=clip.joint_pos[frame][None], joint_vel=clip.joint_vel[frame][None])


@dataclass
class EnvTask:
    """One environment's job: a terrain family and a clip."""
    family: str
    clip: MotionClip

    @property
    def stream_key(self) -> tuple[int, int]:
        """What the environment's random streams are keyed by besides the seed and the episode: its family and
        its clip (by name), never its index, so that the same family and clip draw the same numbers whatever
        else runs beside them."""
        return FAMILIES.index(self.family), int(sha256_bytes(self.clip.name.encode())[:12], 16)


class ReferenceBank:
    """Per-frame reference quantities of every environment's clip, computed once and stacked.

    Row ``offset[e] + frame`` holds environment e's reference at that frame, so one fancy
    index fetches all environments' references per step.
    """

    def __init__(self, clips: list[MotionClip]):
        tables = {k: [] for k in ("root_pos", "root_quat", "root_vel", "torso_rot", "local_body", "command")}
        self.offset = np.zeros(len(clips), dtype=np.int64)
        self.last = np.zeros(len(clips), dtype=np.int64)
        start = 0
        for e, clip in enumerate(clips):
            a, t = clip.body_index(ANCHOR_BODY), clip.body_index(TEACHER_REF_BODY)
            tracked = clip.bodies(TRACKED_BODIES)
            root_p, root_q = clip.body_pos_w[:, a], clip.body_quat_w[:, a]
            tables["root_pos"].append(root_p)
            tables["root_quat"].append(root_q)
            tables["root_vel"].append(clip.body_lin_vel_w[:, a])
            tables["torso_rot"].append(quat_to_matrix(clip.body_quat_w[:, t]))
            tables["local_body"].append(in_anchor_frame(clip.body_pos_w[:, tracked], root_p, root_q))
            tables["command"].append(np.concatenate([clip.joint_pos, clip.joint_vel], axis=1))
            self.offset[e], self.last[e] = start, clip.num_frames - 1
            start += clip.num_frames
        for k, v in tables.items():
            setattr(self, k, np.concatenate(v))
        self.torso_rot_2col = np.ascontiguousarray(self.torso_rot[:, :, :2])

    def rows(self, frame: np.ndarray) -> np.ndarray:
        return self.offset + frame


class BodyReference(ReferenceBank):
    """The reference bank plus the tracked bodies' world pose and velocity tables."""

    def __init__(self, clips: list[MotionClip]):
        super().__init__(clips)
        t = {k: [] for k in ("body_pos", "body_quat", "body_vel", "body_angvel", "joint_pos")}
        for clip in clips:
            idx = clip.bodies(TRACKED_BODIES)
            t["body_pos"].append(clip.body_pos_w[:, idx])
            t["body_quat"].append(clip.body_quat_w[:, idx])
            t["body_vel"].append(clip.body_lin_vel_w[:, idx])
            t["body_angvel"].append(clip.body_ang_vel_w[:, idx])
            t["joint_pos"].append(clip.joint_pos)
        for k, v in t.items():
            setattr(self, k, np.concatenate(v))
