"""Closed-loop tracking of reference clips: policy -> host -> terminations -> metrics.

Each environment runs one (family, clip) pair for a fixed number of robot-seconds with
automatic resets; a reset restarts the clip from time zero at the reference state (no
reset noise unless asked: evaluation disables command reset jitter, report section 6).

The loop is kept lean on purpose (the benchmark holds it within 1.5x of bare MuJoCo
stepping + the ONNX call): reference quantities are tabulated per clip once, and robot
rotations come from MuJoCo's own matrices.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from softtrack.env.core import EnvCore, write_teacher_observation
from softtrack.env.observations import ObservationNoise, draw_noise
from softtrack.env.reference import EnvTask, ReferenceBank
from softtrack.env.terminations import (
    TerminationConfig,
)
from softtrack.env.tracking_error import (
    in_anchor_frame,
    local_error_from_local,
    squared_planar_velocity_error,
    squared_root_error,
)
from softtrack.eval.metrics import AGE_EDGES_S, TrackingStats, age_bins
from softtrack.eval.policies import PolicyInput, observe_teacher
from softtrack.host.mujoco_host import MujocoHost, ResetNoise
from softtrack.robot import TEACHER_REF_BODY, TRACKED_BODIES
from softtrack.teacher import OBS_CLIP, OBS_SIZE, CanonicalView
from softtrack.teacher import OBS_SLICES as S


def pelvis_tilt(xmat_row: np.ndarray) -> float:
    """Angle (rad) between the pelvis z axis and world vertical, from a row-major rotation matrix."""
    return float(np.arccos(np.clip(xmat_row[8], -1.0, 1.0)))


@dataclass
class Trace:
    """Per-step record of one environment for figures."""
    t: list = field(default_factory=list)
    root: list = field(default_factory=list)
    ref_root: list = field(default_factory=list)
    episode: list = field(default_factory=list)


class StepLog:
    """Growing per-step arrays (steps, N, ...) of what the metrics need."""

    def __init__(self, n: int, n_bodies: int, nq: int, nv: int, capacity: int = 1024):
        self.n, self.len, self.nq = n, 0, nq
        shapes = {"frame": ((), np.int64), "episode": ((), np.int64), "qstate": ((nq + nv,), float),
                  "body_pos": ((n_bodies, 3), float), "ref_offset": ((3,), float)}
        self.arrays = {k: np.zeros((capacity, n, *shp), dt) for k, (shp, dt) in shapes.items()}
        self._cap = capacity

    def append(self, frame, episode, qstate, body_pos, ref_offset) -> None:
        if self.len == self._cap:
            self.arrays = {k: np.concatenate([v, np.zeros_like(v)]) for k, v in self.arrays.items()}
            self._cap *= 2
        k, a = self.len, self.arrays
        a["frame"][k], a["episode"][k], a["qstate"][k] = frame, episode, qstate
        a["body_pos"][k], a["ref_offset"][k] = body_pos, ref_offset
        self.len += 1

    def view(self) -> dict[str, np.ndarray]:
        out = {k: v[:self.len] for k, v in self.arrays.items()}
        out["root_pos"] = out["qstate"][..., 0:3]
        out["root_quat"] = out["qstate"][..., 3:7]
        out["root_vel"] = out["qstate"][..., self.nq:self.nq + 3]  # free joint: world-frame linear velocity
        return out


def episode_ages(episode: np.ndarray) -> np.ndarray:
    """(steps, N) episode index of each logged step -> its age in control steps at the step's end (1 for an
    episode's first step)."""
    idx = np.arange(len(episode))[:, None]
    change = np.ones(episode.shape, bool)
    change[1:] = episode[1:] != episode[:-1]
    start = np.maximum.accumulate(np.where(change, idx, 0), axis=0)
    return idx - start + 1


OBS_STREAM, RESET_STREAM = 6, 7  # the streams of an environment's observation corruption and reset noise


class TrackingRunner:
    """The evaluation loop: N environments, each tracking one (family, clip) with automatic resets.

    Per control step: the policy's input (the teacher's observation first), the policy's action, the
    host step (with the soil exchange when a coupling is given), a log row for the metrics, then the
    terminations (section 8) and the resets of the environments that ended. Each reset restarts its
    clip at reference time zero on a free tile of its family (placement, section 8). ``stats`` pools
    the log into per-environment TrackingStats (section 11); ``traces`` gives the pelvis paths.
    """

    def __init__(self, tasks: list[EnvTask], policy: Callable[[PolicyInput], np.ndarray],
                 term_cfg: TerminationConfig = TerminationConfig(), reset_noise: ResetNoise | None = None,
                 seed: int = 0, host: MujocoHost | None = None,
                 on_episode_end: Callable[[dict], None] | None = None, placer=None, coupling=None,
                 obs_noise: ObservationNoise | None = None, depth: float = 0.14, teacher_view=None):
        """``obs_noise``: section 6's observation corruption (evaluation keeps it on, as the report's
        recorded configuration did); ``depth``: the soil bed depth, for moving an environment to another tile
        at a reset. Every random stream (corruption, reset noise, and the placer's when it was given the
        tasks' keys) is drawn from (seed, the environment's family and clip, its episode), restarted at every
        episode: the same policy, family, clip and seed give the same episodes whatever else runs.
        ``teacher_view``: the teacher's view of these environments (its ``observer(n)``; None: the canonical 154
        values, softtrack.teacher.CanonicalView), which builds the teacher's input each step."""
        self.tasks = tasks
        self.obs_noise = obs_noise
        self.seed = int(seed)
        self.keys = [t.stream_key for t in tasks]
        self.n = n = len(tasks)
        self.obs_rngs = [self._rng(e, OBS_STREAM, 0) for e in range(n)]  # section 6's noise, per environment
        self.reset_rngs = [self._rng(e, RESET_STREAM, 0) for e in range(n)]
        self.host = h = host or MujocoHost(n)
        self.policy = policy
        self.reset_noise = reset_noise
        self.placer, self.coupling = placer, coupling  # coupling: HostSoilCoupling (soil backends), or None
        self.refs = ReferenceBank([t.clip for t in tasks])  # row block e: environment e's clip
        self.core = EnvCore(h, coupling, placer, [t.family for t in tasks], [t.clip for t in tasks], self.refs,
                            term_cfg, depth)
        self.ep_index = np.zeros(n, dtype=np.int64)
        self.started_at_zero = np.ones(n, bool)
        self.contact_at_start = np.zeros(n, dtype=np.int64)  # soil contact ticks when the episode began
        self.episode_stats = [TrackingStats(control_dt=h.control_dt) for _ in tasks]
        self.log = StepLog(n, h.model.nbody, h.model.nq, h.model.nv)
        self.on_episode_end = on_episode_end
        self.on_step: Callable[["TrackingRunner"], None] | None = None  # after each step's log row
        self.robot = h.robot
        self.tracked_ids = np.array([h.body_id(b) for b in TRACKED_BODIES])
        self.torso_id = h.body_id(TEACHER_REF_BODY)
        self._buf = None
        self._obs = np.zeros((n, OBS_SIZE), np.float32)  # the teacher's input dtype
        nq = h.model.nq
        qa = np.arange(nq)[h.qpos_adr]
        da = np.arange(h.model.nv)[h.dof_adr]
        self._proprio_idx = np.concatenate([nq + np.arange(3, 6), qa, nq + da])
        self._proprio_offset = np.concatenate([np.zeros(3), self.robot.default_pos, np.zeros(29)])
        self.prev_action = self._obs[:, S["actions"]]  # previous raw action, kept in place in the observation
        self.gravity_noise = np.zeros((n, 3))  # this step's gravity corruption, for a residual's history
        self.teacher_view = CanonicalView(n) if teacher_view is None else teacher_view
        if hasattr(policy, "bind"):  # a privileged policy (planner.sampling) that plans on this loop's simulator
            policy.bind(self)
        if hasattr(policy, "start"):  # a policy with its own per-environment state (the residual's history)
            policy.start(n)
        for e in range(n):
            self._reset(e)
        self._buf = h.gather(h.buffers)
        self.steps_done = 0

    # ---- exact resume: an interrupted evaluation continues from its last snapshot, byte for byte ----------
    def snapshot(self) -> dict:
        """Everything a later step depends on: the world (host, placement, soil), the random streams, the
        episode bookkeeping, the metrics log so far and the policy's own state. NotImplementedError where a
        part cannot snapshot (MPM on a sparse grid, a planner recording its trials)."""
        if not hasattr(self.policy, "snapshot"):
            raise NotImplementedError(f"the policy ({type(self.policy).__name__}) cannot snapshot its state")
        lg = self.log
        return {"steps_done": self.steps_done, "core": self.core.snapshot(), "policy": self.policy.snapshot(),
                "obs_rngs": [r.bit_generator.state for r in self.obs_rngs],
                "reset_rngs": [r.bit_generator.state for r in self.reset_rngs],
                "ep_index": self.ep_index.copy(), "started_at_zero": self.started_at_zero.copy(),
                "contact_at_start": self.contact_at_start.copy(),
                "episode_stats": [copy.deepcopy(s) for s in self.episode_stats],
                "log": {"len": lg.len, "arrays": {k: v[:lg.len].copy() for k, v in lg.arrays.items()}},
                "obs": self._obs.copy(), "gravity_noise": self.gravity_noise.copy(),
                "teacher_view": copy.deepcopy(self.teacher_view.state()),
                "buf": {k: v.copy() for k, v in self._buf.items()}}

    def restore(self, snap: dict) -> None:
        self.core.restore(snap["core"])
        self.policy.restore(snap["policy"])
        for r, st in zip(self.obs_rngs + self.reset_rngs, snap["obs_rngs"] + snap["reset_rngs"]):
            r.bit_generator.state = st
        for k in ("ep_index", "started_at_zero", "contact_at_start"):
            getattr(self, k)[:] = snap[k]
        self.episode_stats = [copy.deepcopy(s) for s in snap["episode_stats"]]
        n = snap["log"]["len"]
        cap = max(self.log._cap, 1 << max(0, (n - 1).bit_length()))
        self.log.arrays = {k: np.concatenate([v, np.zeros((cap - n, *v.shape[1:]), v.dtype)])
                           for k, v in snap["log"]["arrays"].items()}
        self.log.len, self.log._cap = n, cap
        self._obs[:] = snap["obs"]  # prev_action is a view into it
        self.gravity_noise = snap["gravity_noise"].copy()
        self.teacher_view.load_state(copy.deepcopy(snap["teacher_view"]))
        self._buf = {k: v.copy() for k, v in snap["buf"].items()}
        self.steps_done = snap["steps_done"]

    def _rng(self, e: int, stream: int, episode: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, stream, *self.keys[e], int(episode)])

    @property
    def frame(self) -> np.ndarray:
        return self.core.frame

    def _reset(self, e: int) -> None:
        """Environment e restarts its clip at reference time zero on a free tile of its family."""
        self.started_at_zero[e] = True
        self.prev_action[e] = 0.0
        self.teacher_view.reset([e])
        if hasattr(self.policy, "reset"):
            self.policy.reset(e)
        k = int(self.ep_index[e])
        if k > 0:  # episode k's own streams (episode 0's were made with the runner)
            self.obs_rngs[e] = self._rng(e, OBS_STREAM, k)
            self.reset_rngs[e] = self._rng(e, RESET_STREAM, k)
        if self.placer is not None and hasattr(self.placer, "begin_episode"):
            self.placer.begin_episode(e, k)
        self.core.place(e, e, 0, self.reset_noise, self.reset_rngs[e])
        if self.coupling is not None:
            self.contact_at_start[e] = self.coupling.contact_ticks[e]

    def observation(self, rows: np.ndarray | None = None) -> np.ndarray:
        """The teacher's 154 values (layout softtrack.teacher.OBS_SLICES) from the gathered state;
        ``rows``: the reference rows of the current frames, when already known."""
        b = self._buf
        rows = self.refs.offset + self.core.frame if rows is None else rows
        # base_ang_vel (the free joint's angular velocity is in the pelvis frame), dof_pos - default,
        # dof_vel: one gather from [qpos, qvel]; R_robot^T R_ref, first two columns row-major
        robot_torso = b["xmat"][:, self.torso_id].reshape(-1, 3, 3)
        noise = None
        if self.obs_noise is not None:  # each environment's own stream (the terms in the training env's order)
            per_env = [draw_noise(self.obs_noise, r, 1) for r in self.obs_rngs]
            noise = {k: np.concatenate([d[k] for d in per_env]) for k in per_env[0]}
            self.gravity_noise = noise["gravity"]
        return write_teacher_observation(
            self._obs, b["qstate"][:, self._proprio_idx] - self._proprio_offset, self.refs.command[rows],
            np.einsum("nki,nkj->nij", robot_torso, self.refs.torso_rot_2col[rows]).reshape(-1, 6), noise)

    def policy_input(self) -> PolicyInput:
        """This step's observations for the policy (the teacher's 154 values built first, then the teacher's own
        input by its view)."""
        rows = self.refs.offset + self.core.frame
        obs, b = self.observation(rows), self._buf
        inp = PolicyInput(obs, self.gravity_noise, b["qpos"], b["qvel"], self.refs, rows, self.core.ref_offset)
        inp.teacher_input = observe_teacher(self.teacher_view, inp)
        return inp

    def step(self) -> None:
        self.steps_done += 1
        action = self.policy(self.policy_input())
        h, core = self.host, self.core
        b = self._buf = core.advance(action)
        np.minimum(np.maximum(action, -OBS_CLIP), OBS_CLIP, out=self.prev_action, casting="unsafe")
        root_p, root_q = b["qpos"][:, 0:3], b["qpos"][:, 3:7]
        refs, rows = self.refs, self.refs.offset + core.frame
        # metrics are computed in bulk from this log (see `stats`), keeping the loop lean
        self.log.append(core.frame, self.ep_index, b["qstate"], b["xpos"], core.ref_offset)
        if self.on_step is not None:  # a reader only (eval.recording.Recorder): it changes nothing
            self.on_step(self)
        _, end = core.ends(root_p, root_q, refs.root_pos[rows] + core.ref_offset, refs.root_quat[rows], always=False)
        if end is None:
            return
        age = core.ep_steps * h.control_dt
        for e in np.flatnonzero(end.done):
            contact_s = (float((self.coupling.contact_ticks[e] - self.contact_at_start[e]) * h.dt)
                         if self.coupling is not None else 0.0)
            tilt = pelvis_tilt(b["xmat"][e, h.root_body])
            self.episode_stats[e].add_end(end, e, bool(self.started_at_zero[e]), float(age[e]), contact_s, tilt)
            if self.on_episode_end:
                kind = "failure" if end.failed[e] else "reference_end" if end.reference_end[e] else "time_limit"
                self.on_episode_end({
                    "family": self.tasks[e].family, "clip": self.tasks[e].clip.name,
                    "episode": int(self.ep_index[e]), "end": kind, "age_s": float(age[e]),
                    "criteria": [c for c, v in end.criteria.items() if v[e]], "pelvis_tilt_rad": tilt,
                    "soil_contact_s": contact_s, "started_at_zero": bool(self.started_at_zero[e])})
            self.ep_index[e] += 1
            self._reset(e)
        self._buf = h.gather(h.buffers)

    def step_errors(self) -> dict[str, np.ndarray]:
        """Per-step, per-environment errors (steps, N) from the log, against the reference frames."""
        lg = self.log.view()
        rows = self.refs.offset[None, :] + lg["frame"]
        ref_p = self.refs.root_pos[rows] + lg["ref_offset"]
        local = in_anchor_frame(lg["body_pos"][:, :, self.tracked_ids], lg["root_pos"], lg["root_quat"])
        return {
            "sq_root": squared_root_error(lg["root_pos"], ref_p),
            "sq_planar_vel": squared_planar_velocity_error(lg["root_vel"], self.refs.root_vel[rows]),
            "local_body": local_error_from_local(local, self.refs.local_body[rows]),
            "root_pos": lg["root_pos"], "ref_root_pos": ref_p, "episode": lg["episode"],
        }

    @property
    def stats(self) -> list[TrackingStats]:
        """Per-environment statistics: step sums from the log + episode ends."""
        err = self.step_errors()
        bins = age_bins(episode_ages(err["episode"]) * self.host.control_dt)
        out = []
        for e, ep in enumerate(self.episode_stats):
            s = TrackingStats(**{**ep.__dict__, "failures_by_criterion": dict(ep.failures_by_criterion),
                                 "failure_ages_s": list(ep.failure_ages_s)})
            s.steps = len(err["sq_root"])
            s.sq_root_err = float(err["sq_root"][:, e].sum())
            s.sq_planar_vel_err = float(err["sq_planar_vel"][:, e].sum())
            s.local_body_err = float(err["local_body"][:, e].sum())
            for k, v in (("steps_by_age", np.ones_like(err["sq_root"][:, e])), ("sq_root_by_age", err["sq_root"][:, e]),
                         ("sq_planar_vel_by_age", err["sq_planar_vel"][:, e])):
                setattr(s, k, np.bincount(bins[:, e], weights=v, minlength=len(AGE_EDGES_S)).tolist())
            s.steps_by_age = [int(round(n)) for n in s.steps_by_age]
            if self.coupling is not None:
                s.soil_contact_s = float(self.coupling.contact_ticks[e] * self.host.dt)
            out.append(s)
        return out

    @property
    def traces(self) -> list[Trace]:
        err = self.step_errors()
        t = np.arange(1, len(err["sq_root"]) + 1) * self.host.control_dt
        return [Trace(t=list(t), root=list(err["root_pos"][:, e]), ref_root=list(err["ref_root_pos"][:, e]),
                      episode=list(err["episode"][:, e])) for e in range(self.n)]

    def run(self, duration_s: float, progress: Callable[[float], None] | None = None,
            after_step: Callable[["TrackingRunner"], bool] | None = None) -> list[TrackingStats] | None:
        """Step until ``duration_s`` of robot time per environment (counting steps already done by a
        restored runner). ``after_step``: called after every step; returning True stops the run early
        (an interruption), and run returns None."""
        steps = int(round(duration_s / self.host.control_dt))
        while self.steps_done < steps:
            self.step()
            if progress:
                progress(self.n * self.host.control_dt)
            if after_step is not None and after_step(self) and self.steps_done < steps:
                return None
        return self.stats
