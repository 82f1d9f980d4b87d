"""Closed-loop tracking of reference clips: policy -> host -> terminations -> metrics.

Each environment runs one (family, clip) pair for a fixed number of robot-seconds with
automatic resets; a reset restarts the clip from time zero at the reference state (no
reset noise unless asked: evaluation disables command reset jitter, report section 6).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from softtrack.env.terminations import (AnchorPosTermination, TerminationConfig, anchor_ori_full, episode_time_limit,
                                        resolve, tile_boundary, time_out)
from softtrack.eval.metrics import TrackingStats, local_body_error, squared_planar_velocity_error, squared_root_error
from softtrack.host.mujoco_host import MujocoHost, ResetNoise, RobotState
from softtrack.motion.clip import MotionClip
from softtrack.policy.teacher import OBS_CLIP, build_observation
from softtrack.robot import ANCHOR_BODY, JOINT_NAMES, TEACHER_REF_BODY, TRACKED_BODIES


def reference_state(clip: MotionClip, frame: int) -> RobotState:
    r = clip.body_index(ANCHOR_BODY)
    return RobotState(
        root_pos=clip.body_pos_w[frame, r][None], root_quat=clip.body_quat_w[frame, r][None],
        root_lin_vel=clip.body_lin_vel_w[frame, r][None], root_ang_vel=clip.body_ang_vel_w[frame, r][None],
        joint_pos=clip.joint_pos[frame][None], joint_vel=clip.joint_vel[frame][None])


@dataclass
class EnvTask:
    """One environment's job: a family label, a clip, and (later) a tile with bounds."""
    family: str
    clip: MotionClip
    tile_lower_xy: np.ndarray | None = None
    tile_upper_xy: np.ndarray | None = None


@dataclass
class Trace:
    """Per-step record of one environment for figures."""
    t: list = field(default_factory=list)
    root: list = field(default_factory=list)
    ref_root: list = field(default_factory=list)
    episode: list = field(default_factory=list)


class TeacherPolicy:
    """Mean action of the frozen teacher (the residual wraps this later)."""

    def __init__(self, teacher):
        self.teacher = teacher

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.teacher.act(obs)


class TrackingRunner:
    def __init__(self, tasks: list[EnvTask], policy: Callable[[np.ndarray], np.ndarray],
                 term_cfg: TerminationConfig = TerminationConfig(), reset_noise: ResetNoise | None = None,
                 seed: int = 0, host: MujocoHost | None = None, record_trace: bool = True,
                 on_episode_end: Callable[[dict], None] | None = None):
        self.tasks = tasks
        self.n = len(tasks)
        self.host = host or MujocoHost(self.n)
        self.policy = policy
        self.term_cfg = term_cfg
        self.reset_noise = reset_noise
        self.rng = np.random.default_rng(seed)
        self.anchor_term = AnchorPosTermination(self.n, term_cfg)
        self.frame = np.zeros(self.n, dtype=np.int64)
        self.ep_steps = np.zeros(self.n, dtype=np.int64)
        self.ep_index = np.zeros(self.n, dtype=np.int64)
        self.started_at_zero = np.ones(self.n, bool)
        self.prev_action = np.zeros((self.n, 29))
        self.stats = [TrackingStats(control_dt=self.host.control_dt) for _ in tasks]
        self.traces = [Trace() for _ in tasks] if record_trace else None
        self.on_episode_end = on_episode_end
        h = self.host
        self.robot = h.robot
        self.tracked_ids = np.array([h.body_id(b) for b in TRACKED_BODIES])
        self.torso_id = h.body_id(TEACHER_REF_BODY)
        self.anchor_id = h.body_id(ANCHOR_BODY)
        # per-clip body index tables
        self._clip_idx = [(t.clip.body_index(ANCHOR_BODY), t.clip.body_index(TEACHER_REF_BODY),
                           t.clip.bodies(TRACKED_BODIES)) for t in tasks]
        self._last = np.array([t.clip.num_frames - 1 for t in tasks])
        for e in range(self.n):
            self._reset(e)

    def _reset(self, e: int) -> None:
        clip = self.tasks[e].clip
        self.frame[e] = 0
        self.ep_steps[e] = 0
        self.started_at_zero[e] = True
        self.prev_action[e] = 0.0
        self.anchor_term.reset([e])
        self.host.reset([e], reference_state(clip, 0), self.reset_noise, self.rng)

    def _ref(self, e: int, frame: int):
        clip = self.tasks[e].clip
        a, t, tr = self._clip_idx[e]
        return clip, a, t, tr, frame

    def observation(self) -> np.ndarray:
        h = self.host
        st = h.state()
        torso_q = np.stack([d.xquat[self.torso_id] for d in h.datas])
        ref_jp = np.stack([t.clip.joint_pos[f] for t, f in zip(self.tasks, self.frame)])
        ref_jv = np.stack([t.clip.joint_vel[f] for t, f in zip(self.tasks, self.frame)])
        ref_tq = np.stack([t.clip.body_quat_w[f, ci[1]] for t, f, ci in zip(self.tasks, self.frame, self._clip_idx)])
        return build_observation(self.prev_action, h.local_ang_vel(), st.joint_pos - self.robot.default_pos,
                                 st.joint_vel, ref_jp, ref_jv, torso_q, ref_tq)

    def step(self) -> None:
        obs = self.observation()
        action = np.asarray(self.policy(obs), dtype=float)
        self.host.step(action)
        self.prev_action = np.clip(action, -OBS_CLIP, OBS_CLIP)
        self.frame += 1
        self.ep_steps += 1
        age = self.ep_steps * self.host.control_dt
        h = self.host
        st = h.state()
        body_p, _ = h.body_pose(self.tracked_ids)
        ref_root_p = np.stack([t.clip.body_pos_w[f, ci[0]] for t, f, ci in zip(self.tasks, self.frame, self._clip_idx)])
        ref_root_q = np.stack([t.clip.body_quat_w[f, ci[0]] for t, f, ci in zip(self.tasks, self.frame, self._clip_idx)])
        ref_root_v = np.stack([t.clip.body_lin_vel_w[f, ci[0]] for t, f, ci in zip(self.tasks, self.frame, self._clip_idx)])
        ref_body_p = np.stack([t.clip.body_pos_w[f, ci[2]] for t, f, ci in zip(self.tasks, self.frame, self._clip_idx)])
        sq_root = squared_root_error(st.root_pos, ref_root_p)
        sq_vel = squared_planar_velocity_error(st.root_lin_vel, ref_root_v)
        local = local_body_error(body_p, st.root_pos, st.root_quat, ref_body_p, ref_root_p, ref_root_q)
        criteria = {
            "anchor_pos": self.anchor_term(st.root_pos, ref_root_p, age, h.control_dt),
            "anchor_ori_full": anchor_ori_full(st.root_quat, ref_root_q, self.term_cfg),
        }
        if self.tasks[0].tile_lower_xy is not None:
            lo = np.stack([t.tile_lower_xy for t in self.tasks])
            hi = np.stack([t.tile_upper_xy for t in self.tasks])
            criteria["tile_boundary"] = tile_boundary(st.root_pos[:, :2], lo, hi)
        end = resolve(criteria, time_out(self.frame, self._last),
                      episode_time_limit(self.ep_steps, h.control_dt, self.term_cfg))
        for e in range(self.n):
            self.stats[e].add_step(sq_root[e], sq_vel[e], local[e])
            if self.traces is not None:
                tr = self.traces[e]
                tr.t.append(float(self.stats[e].steps * h.control_dt))
                tr.root.append(st.root_pos[e].copy())
                tr.ref_root.append(ref_root_p[e].copy())
                tr.episode.append(int(self.ep_index[e]))
            if end.done[e]:
                self.stats[e].add_end(end, e, bool(self.started_at_zero[e]), float(age[e]))
                if self.on_episode_end:
                    kind = ("failure" if end.failed[e] else "reference_end" if end.reference_end[e] else "time_limit")
                    self.on_episode_end({
                        "family": self.tasks[e].family, "clip": self.tasks[e].clip.name,
                        "episode": int(self.ep_index[e]), "end": kind, "age_s": float(age[e]),
                        "criteria": [c for c, v in end.criteria.items() if v[e]]})
                self.ep_index[e] += 1
                self._reset(e)

    def run(self, duration_s: float, progress: Callable[[float], None] | None = None) -> list[TrackingStats]:
        steps = int(round(duration_s / self.host.control_dt))
        for k in range(steps):
            self.step()
            if progress:
                progress(self.n * self.host.control_dt)
        return self.stats


__all__ = ["EnvTask", "TrackingRunner", "TeacherPolicy", "reference_state", "JOINT_NAMES"]
