"""Batched training environment: N robots on one MuJoCo host and one soil backend.

Per control step (``step``): the action goes to the host (clip +-20, scale, offset, PD inside
every tick, soil exchanged after every tick), then the reward terms of the run's profile (section 7), the
terminations (section 8), the truncation bootstrap observation, the selective resets of the
finished environments only, and the next observation groups (section 6).

Episode ends are kept apart: ``failed`` (task failure), ``reference_end`` (native time_out)
and ``truncated`` (the 10 s episode limit, artificial); only truncation is bootstrapped, from the
critic observation of the pre-reset successor state, computed on cloned histories.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from softtrack.env import observations as O
from softtrack.env.core import EnvCore, write_teacher_observation
from softtrack.env.reference import BodyReference
from softtrack.env.rewards import RewardConfig, compute_raw_terms, total_reward
from softtrack.env.state import ReferenceStep, RobotStep, StepState
from softtrack.env.terminations import (
    TerminationConfig,
)
from softtrack.env.tracking_error import in_anchor_frame, squared_root_error
from softtrack.host.mujoco_host import NonFiniteStateError, ResetNoise
from softtrack.motion.clip import MotionClip
from softtrack.motion.library import future_frames, sample_start_frame
from softtrack.robot import ANCHOR_BODY, COMMAND_CLIP, TEACHER_REF_BODY, TRACKED_BODIES
from softtrack.rotations import quat_conj, quat_mul, quat_to_matrix, yaw_of
from softtrack.soil.config import SoilConfig
from softtrack.soil.coupling import FOOT_LINK_PATTERN
from softtrack.soil.mpm import MPMConfig
from softtrack.teacher import OBS_SIZE, CanonicalView
from softtrack.teacher import OBS_SLICES as S
from softtrack.terrain.families import Family
from softtrack.terrain.placement import PlacementConfig

# undesired-contact exemptions (section 7): ankle pitch/roll, wrist-yaw and elbow links
CONTACT_EXEMPT = ("ankle_pitch_link", "ankle_roll_link", "wrist_yaw_link", "elbow_link", "foot_contact_point")
WRISTS = ("left_wrist_yaw_link", "right_wrist_yaw_link")


@dataclass(frozen=True)
class EnvConfig:
    """The training environment (report sections 6-8)."""
    families: tuple[Family, ...] = ("ground", "sand", "mud", "sand_mud")
    """Terrain families; environment e keeps family e mod len(families) (section 4.1: the training
    families, 25 % of the slots each; the mixed evaluation family adds rocks)."""
    clips: tuple[str, ...] = ("train",)
    """Window set (dev, train, reserved), SET:WINDOW or npz paths, each optionally @RATE to play it
    RATE times as fast (e.g. train train@1.5); each reset samples one clip uniformly."""
    soil: SoilConfig = field(default_factory=lambda: SoilConfig(backend="surrogate", mpm=MPMConfig(voxel=0.08)))
    """The ground: --soil rigid|surrogate|mpm (surrogate by default), --depth, --voxel (0.08 for a CPU),
    --mpm.*, --surrogate.* (soil/config.py)."""
    terminations: TerminationConfig = field(default_factory=TerminationConfig)
    rewards: RewardConfig = field(default_factory=RewardConfig)
    """The reward profile (section 7): weights and kernel widths, recorded in config.json."""
    reset_noise: bool = True
    """Section 8's reset noise at every reset."""
    obs_noise: bool = True
    """Section 6's observation corruption (evaluation keeps it too: `evaluate --no-obs-noise` turns it off there)."""
    phase_sampling: bool = True
    """Start at a sampled phase (section 6); off: always at time zero."""
    zero_start_fraction: float = 0.0
    """Section 13 priority 1: this fraction of resets starts at reference time zero (full-reference starts)."""
    terrain_seed: int = 0
    """Seed of the tiled terrain map: which tile of each level holds which mix of ground, sand, mud and rock,
    and the rocks' sizes and places."""
    host_threads: int = 1
    """Threads stepping the MuJoCo environments (results are identical for any count)."""
    placement: PlacementConfig = field(default_factory=PlacementConfig)
    streams: Literal["shared", "per-env", "twins"] = "shared"
    """Random streams: one shared by all environments (resets, placement, observation noise; the
    default, what every shipped result used) or one per environment with its own tiles, so an
    environment's experience does not depend on which others run beside it: what `torchrun` training
    (environments split over processes) needs, and gives the same run as one process with it. `twins`:
    per-environment streams where environments 2k and 2k+1 share one stream, family and tile (each its own
    simulation), for antithetic action noise (--ppo.antithetic); a pair restarts together (when one twin's
    episode ends the other's is cut and bootstrapped like the time limit), so it keeps sharing its stream."""


@dataclass
class StepResult:
    reward: np.ndarray  # (N,)
    terms: dict[str, np.ndarray]  # weighted terms (N,) each, what the logs show
    raw_terms: dict[str, np.ndarray]  # the same terms before weighting (N,) each
    failed: np.ndarray
    reference_end: np.ndarray
    truncated: np.ndarray
    terminal_critic: np.ndarray | None  # (N, CRITIC_SIZE), rows valid where truncated
    criteria: dict[str, np.ndarray]
    root_error_sq: np.ndarray  # (N,) squared 3D pelvis/reference distance after the step, before resets
    partner_end: np.ndarray | None = None
    """(N,) bool, twins only: this episode was cut because its twin's ended (counted in ``truncated``,
    bootstrapped like the time limit), so the pair restarts together from one draw of its stream."""


def env_families(families: tuple[str, ...], n_envs: int, twins: bool = False) -> list[str]:
    """Environment e keeps family e mod len(families) (twins: the pair e // 2 does)."""
    return [families[(e // 2 if twins else e) % len(families)] for e in range(n_envs)]


def tile_holders(families: tuple[str, ...], n_envs: int, streams: str) -> list[str]:
    """The family of each holder of a tile: every environment, or every twin pair (--env.streams twins)."""
    twins = streams == "twins"
    return env_families(families, n_envs, twins)[::2 if twins else 1]


def check_tiles(families: list[str], terrain) -> None:
    """Active robots never share a tile (section 8): refuse more environments than tiles per family."""
    from softtrack.terrain.placement import NoFreeTileError

    for f in sorted(set(families)):
        need, have = families.count(f), len(terrain.tiles_of(f))
        if need > have:
            raise NoFreeTileError(f"{need} environments of family {f} but the map has {have} {f} tiles; "
                                  f"use fewer --envs or other --env.families")


class TrackingEnv:
    """The batched training environment: N robots on one MuJoCo host and one soil backend.

    Environment e keeps terrain family e mod len(families) and, at every reset, a sampled clip,
    start phase (section 6) and free tile (section 8). ``step(action)`` returns a StepResult (reward,
    weighted terms, the three kinds of episode end, the truncation bootstrap observation) and leaves
    the next observation groups in ``obs`` (actor, teacher, teacher_mean, critic). ``snapshot`` and
    ``restore`` give exact resume for rigid and surrogate soil.
    """

    def __init__(self, cfg: EnvConfig, n_envs: int, teacher_mean, seed: int = 0, clips: list[MotionClip] | None = None,
                 drive=None, part: tuple[int, int] | None = None, teacher_view=None):
        """``teacher_mean``: callable (N, teacher input) float32 -> (N, 29), the frozen teacher's mean action in
        our joint order, on the input ``teacher_view`` builds (the teacher's ``observer(n_envs)``; None: the
        canonical 154 values, softtrack.teacher.CanonicalView); ``drive``: the teacher's PD drive (robot.Drive;
        None: the report's); ``part``
        (offset, total): these ``n_envs`` are environments offset .. offset + n_envs - 1 of ``total``
        split over processes (families and random streams by global index; needs per-env streams)."""
        from softtrack.motion.library import resolve_clips
        from softtrack.soil.setup import build_world
        from softtrack.terrain.families import check_families
        from softtrack.terrain.map import build_map
        from softtrack.terrain.placement import Placer

        self.cfg, self.n = cfg, n_envs
        n = n_envs
        self.teacher_mean = teacher_mean
        self.teacher_view = CanonicalView(n) if teacher_view is None else teacher_view
        self.rng = np.random.default_rng(seed)
        offset, total = part if part is not None else (0, n)
        if part is not None and cfg.streams == "shared":
            raise ValueError("environments split over processes need per-environment streams (--env.streams per-env)")
        twins = cfg.streams == "twins"
        if twins and (total % 2 or offset % 2 or n % 2):
            raise ValueError("--env.streams twins needs an even number of environments (in every process)")
        # each environment's stream: its own global index, or its pair's (twins)
        streams = [e // 2 if twins else e for e in range(offset, offset + n)]
        self.env_rngs = None if cfg.streams == "shared" else [np.random.default_rng([seed, k]) for k in streams]
        families = check_families(cfg.families)
        all_families = env_families(families, total, twins)
        self.clips = clips if clips is not None else resolve_clips(cfg.clips)
        self.families = all_families[offset:offset + n]
        self.terrain = build_map(cfg.terrain_seed)
        stream_families = tile_holders(families, total, cfg.streams)  # a twin pair holds one tile
        check_tiles(stream_families, self.terrain)
        self.placer = Placer(self.terrain, cfg.placement, seed=seed,
                             streams=None if self.env_rngs is None else (stream_families, streams))
        self.host, self.coupling = build_world(cfg.soil, self.families, self.placer, cfg.host_threads, drive=drive)
        h = self.host
        self.robot = h.robot
        self.refs = BodyReference(self.clips)
        self.clip_lengths = np.array([c.duration for c in self.clips])
        self.fps = np.array([c.fps for c in self.clips])
        m = h.model
        self.tracked = np.array([h.body_id(b) for b in TRACKED_BODIES])
        self.k_anchor = TRACKED_BODIES.index(ANCHOR_BODY)
        self.k_torso = TRACKED_BODIES.index(TEACHER_REF_BODY)
        self.k_wrists = np.array([TRACKED_BODIES.index(w) for w in WRISTS])
        self.torso_id = h.body_id(TEACHER_REF_BODY)
        names = [m.body(i).name for i in range(m.nbody)]
        self.contact_selected = np.array([i > 0 and not any(x in nm for x in CONTACT_EXEMPT)
                                          for i, nm in enumerate(names)])
        self.foot_ids = np.array([i for i, nm in enumerate(names) if FOOT_LINK_PATTERN in nm and nm.endswith("roll_link")])
        h.watch_contacts(self.contact_selected)
        h.qvel_before_last_tick = np.zeros((n, m.nv))
        nq = m.nq
        self._qa = np.arange(nq)[h.qpos_adr]
        self._da = np.arange(m.nv)[h.dof_adr]
        self._ankle_dofs = self._da[self.robot.ankle_mask]
        # per-environment episode state: clip, frame, placement and terminations live in the shared core
        self.core = EnvCore(h, self.coupling, self.placer, self.families, self.clips, self.refs, cfg.terminations,
                            cfg.soil.depth)
        self.prev_action = np.zeros((n, 29))  # last command sent (raw), for the teacher's input
        self.prev_applied = np.zeros((n, 29))  # last command after the +-20 clip, for action_rate
        self.history = O.History(n)  # the actor's (corrupted when obs_noise)
        self._clean_history = O.History(n)  # the critic's, noiseless
        self.noise = O.ObservationNoise() if cfg.obs_noise else None
        self._weights = cfg.rewards.weight_dict()
        self.reset_noise = ResetNoise() if cfg.reset_noise else None
        self.episode_starts = []  # (env, clip, start_frame) of every reset: coverage receipts
        self._reset(np.arange(n))
        self.obs = self._observe()

    # ---- resets --------------------------------------------------------------------------
    def _reset(self, envs: np.ndarray) -> None:
        """Each environment in ``envs`` starts a sampled clip at a sampled phase (section 6) on a free tile."""
        for e in envs:
            rng = self.rng if self.env_rngs is None else self.env_rngs[e]
            c = int(rng.integers(len(self.clips)))
            clip = self.clips[c]
            start = sample_start_frame(rng, clip.duration, clip.fps) if self.cfg.phase_sampling else 0
            if self.cfg.zero_start_fraction > 0 and rng.uniform() < self.cfg.zero_start_fraction:
                start = 0
            self.episode_starts.append((int(e), clip.name, int(start)))
            self.core.place(int(e), c, start, self.reset_noise, rng)
        self.prev_action[envs] = 0.0
        self.prev_applied[envs] = 0.0
        self.history.reset(envs)
        self._clean_history.reset(envs)
        self.teacher_view.reset(envs)

    # the core's episode state, by name (tests, snapshots)
    clip_of = property(lambda self: self.core.clip_of)
    frame = property(lambda self: self.core.frame)
    ep_steps = property(lambda self: self.core.ep_steps)
    ref_offset = property(lambda self: self.core.ref_offset)

    # ---- state ---------------------------------------------------------------------------
    def _rows(self, frame=None):
        return self.core.rows(frame)

    def _read_state(self, gather: bool = True) -> RobotStep:
        """Robot state of all environments from the host (after mj_step1: kinematics are current);
        ``gather=False`` reuses the buffers the host's step just filled."""
        h = self.host
        b = h.gather(h.buffers) if gather else h.buffers
        n, B = self.n, len(self.tracked)
        quat, cvel = np.zeros((n, B, 4)), np.zeros((n, B, 6))
        com = np.zeros((n, 3))
        for e, d in enumerate(h.datas):
            quat[e] = d.xquat[self.tracked]
            cvel[e] = d.cvel[self.tracked]
            com[e] = d.subtree_com[h.root_body]
        acc = h.last_tick_acceleration()[:, self._ankle_dofs]
        pos = b["xpos"][:, self.tracked]
        ang = cvel[..., :3]
        # cvel is [angular, linear] at the root's subtree COM: move the linear part to each body origin
        lin = cvel[..., 3:] + np.cross(ang, pos - com[:, None])
        qpos, qvel = b["qpos"], b["qvel"]
        return RobotStep(qpos=qpos, qvel=qvel, root_pos=qpos[:, 0:3], root_quat=qpos[:, 3:7], root_vel=qvel[:, 0:3],
                         ang_vel_b=qvel[:, 3:6], joint_pos=qpos[:, self._qa], joint_vel=qvel[:, self._da], body_pos=pos,
                         body_quat=quat, body_vel=lin, body_angvel=ang, ankle_acc=acc,
                         torso_xmat=b["xmat"][:, self.torso_id].reshape(-1, 3, 3))

    def _reference(self, rows) -> ReferenceStep:
        r = self.refs
        return ReferenceStep(anchor_pos=r.root_pos[rows] + self.ref_offset, anchor_quat=r.root_quat[rows],
                             anchor_vel=r.root_vel[rows], body_pos=r.body_pos[rows] + self.ref_offset[:, None],
                             body_quat=r.body_quat[rows], body_vel=r.body_vel[rows], body_angvel=r.body_angvel[rows])

    def _sample(self, st: RobotStep) -> dict:
        return {"gravity": O.gravity_in_body(st.root_quat), "base_ang_vel": st.ang_vel_b,
                "joint_pos": st.joint_pos - self.robot.default_pos, "joint_vel": st.joint_vel,
                "prev_action": np.clip(self.prev_action, -O.PROPRIO_CLIP, O.PROPRIO_CLIP)}

    def _critic(self, st: RobotStep, ref: ReferenceStep, history_flat: np.ndarray, rows: np.ndarray, idx) -> np.ndarray:
        """Critic observation (rows ``idx``), layout observations.CRITIC_LAYOUT."""
        g = lambda a: a[idx]  # noqa: E731
        root_p, root_q, root_v = g(st.root_pos), g(st.root_quat), g(st.root_vel)
        ref_p, ref_q = g(ref.anchor_pos), g(ref.anchor_quat)
        yaw, ref_yaw = yaw_of(root_q), yaw_of(ref_q)
        k = len(root_p)
        rel = quat_to_matrix(quat_mul(quat_conj(root_q), ref_q))[:, :, :2].reshape(k, 6)
        r = self.refs
        last = (r.offset + r.last)[self.clip_of][idx]
        fut = future_frames(rows[idx], self.fps[self.clip_of][idx, None], last)  # rows of the clip table
        fut_anchor = r.root_pos[fut] + self.ref_offset[idx, None] - root_p[:, None]
        mat_force = (self.coupling.material_force[idx][:, self.foot_ids] / 100.0 if self.coupling is not None
                     else np.zeros((k, 2)))
        parts = [
            history_flat,
            O.feedback_features(root_p, root_q, root_v, ref_p, g(ref.anchor_vel)),
            root_p[:, 2:3],
            O.heading_rotate_inverse(yaw, root_v),
            rel,
            in_anchor_frame(g(st.body_pos), root_p, root_q).reshape(k, -1),
            in_anchor_frame(g(ref.body_pos), ref_p, ref_q).reshape(k, -1),
            O.heading_rotate_inverse(yaw, g(st.body_vel)).reshape(k, -1),
            O.heading_rotate_inverse(ref_yaw, g(ref.body_vel)).reshape(k, -1),
            r.command[rows[idx]],
            r.joint_pos[fut].reshape(k, -1),
            O.heading_rotate_inverse(yaw, fut_anchor).reshape(k, -1),
            mat_force,
        ]
        return np.concatenate(parts, axis=1).astype(np.float32)

    def _observe(self, current: tuple | None = None) -> dict:
        """Push this step's sample and build the actor, teacher and critic groups for all environments.
        ``current``: (state, rows, reference) already read this step, when no environment was reset since."""
        if current is None:
            st = self._read_state()
            rows = self._rows()
            current = (st, rows, self._reference(rows))
        st, rows, ref = current
        sample = self._sample(st)
        noisy = O.corrupt(sample, self.noise, self.rng if self.env_rngs is None else self.env_rngs)
        teacher_obs = np.empty((self.n, OBS_SIZE), np.float32)
        teacher_obs[:, S["actions"]] = self.prev_action
        proprio = np.concatenate([noisy["base_ang_vel"], noisy["joint_pos"], noisy["joint_vel"]], axis=1)
        ref_ori = np.einsum("nki,nkj->nij", st.torso_xmat, self.refs.torso_rot_2col[rows]).reshape(-1, 6)
        write_teacher_observation(teacher_obs, proprio, self.refs.command[rows], ref_ori + noisy.pop("anchor_ori"))
        if not self.teacher_view.canonical_only:
            teacher_obs = self.teacher_view.observe(teacher_obs, st.root_quat, noisy["gravity"], self.refs, rows,
                                                    self.refs.offset[self.core.clip_of] + self.core.last)
        self.history.push(noisy)
        self._clean_history.push(sample)
        mean = np.asarray(self.teacher_mean(teacher_obs), np.float32)
        feedback = O.feedback_features(st.root_pos, st.root_quat, st.root_vel, ref.anchor_pos,
                                       ref.anchor_vel)
        actor = O.actor_observation(self.history.flat(), mean, feedback)
        critic = self._critic(st, ref, self._clean_history.flat(), rows, slice(None))
        for name, x in (("actor", actor), ("teacher", teacher_obs), ("critic", critic)):
            if not math.isfinite(float(x.sum())):
                bad = np.argwhere(~np.isfinite(x))[0]
                raise NonFiniteStateError(f"non-finite {name} observation, env {bad[0]}, index {bad[1]}")
        return {"actor": actor, "teacher": teacher_obs, "teacher_mean": mean, "critic": critic}

    # ---- step ----------------------------------------------------------------------------
    def step(self, action: np.ndarray) -> StepResult:
        h, cfg = self.host, self.cfg
        action = np.asarray(action, dtype=float)
        if self.coupling is not None:
            self.coupling.material_peak[:] = 0.0
        self.core.advance(action)
        applied = np.clip(action, -COMMAND_CLIP, COMMAND_CLIP)
        st = self._read_state(gather=False)
        rows = self._rows()
        ref = self._reference(rows)
        s = StepState(robot=st, ref=ref, action=applied, prev_action=self.prev_applied, host_force=h.contact_peak,
                      material_force=(self.coupling.material_peak if self.coupling is not None
                                      else np.zeros_like(h.contact_peak)),
                      contact_selected=self.contact_selected, soft_lower=self.robot.soft_lower,
                      soft_upper=self.robot.soft_upper, torso=self.k_torso, wrists=self.k_wrists)
        raw = compute_raw_terms(s, cfg.rewards)
        reward, weighted = total_reward(raw, self._weights, cfg.rewards.nonnegative_total)
        if not math.isfinite(float(reward.sum())):
            bad = [k for k, v in raw.items() if not np.isfinite(v).all()]
            raise NonFiniteStateError(f"non-finite reward terms {bad}")
        self.prev_action[:] = action
        self.prev_applied[:] = applied
        criteria, end = self.core.ends(st.root_pos, st.root_quat, ref.anchor_pos, ref.anchor_quat)  # section 8
        # st holds views of the host's gather buffers, which the resets below overwrite
        root_error_sq = squared_root_error(st.root_pos, ref.anchor_pos)
        truncated, partner_end = end.time_limit, None
        if self.cfg.streams == "twins":
            # A pair restarts together: one twin resetting alone would draw its shared stream out of step
            # with the other's, and the pair would stop sharing resets, placements and noise for good.
            # The survivor's cut is artificial, so it is bootstrapped like the time limit.
            pair_done = end.done.reshape(-1, 2).any(axis=1).repeat(2)
            partner_end = pair_done & ~end.done
            truncated = end.time_limit | partner_end
        terminal = None
        trunc = np.flatnonzero(truncated)
        if len(trunc):
            # successor value: the pre-reset state, its sample pushed onto a clone of the clean history
            clone = O.History(self.n)
            clone.load_state(self._clean_history.state())
            clone.push(self._sample(st))
            terminal = np.zeros((self.n, O.CRITIC_SIZE), np.float32)
            terminal[trunc] = self._critic(st, ref, clone.flat()[trunc], rows, trunc)
        done = np.flatnonzero(end.done | truncated)
        if len(done):
            self._reset(done)
            self.obs = self._observe()  # the reset environments' new state
        else:
            self.obs = self._observe((st, rows, ref))
        return StepResult(reward=reward, terms=weighted, raw_terms=raw, failed=end.failed, reference_end=end.reference_end,
                          truncated=truncated, terminal_critic=terminal, criteria=criteria,
                          root_error_sq=root_error_sq, partner_end=partner_end)

    # ---- exact resume --------------------------------------------------------------------
    def snapshot(self) -> dict:
        snap = {"core": self.core.snapshot(), "rng": self.rng.bit_generator.state,
                "env_rngs": None if self.env_rngs is None else [r.bit_generator.state for r in self.env_rngs],
                "history": self.history.state(), "clean_history": self._clean_history.state(),
                "teacher_view": copy.deepcopy(self.teacher_view.state()),
                "episode_starts": list(self.episode_starts), "obs": {k: v.copy() for k, v in self.obs.items()}}
        for k in ("prev_action", "prev_applied"):
            snap[k] = getattr(self, k).copy()
        return snap

    def restore(self, snap: dict) -> None:
        self.core.restore(snap["core"])
        self.rng.bit_generator.state = snap["rng"]
        for r, st in zip(self.env_rngs or (), snap.get("env_rngs") or ()):
            r.bit_generator.state = st
        self.history.load_state(snap["history"])
        self._clean_history.load_state(snap["clean_history"])
        self.teacher_view.load_state(copy.deepcopy(snap["teacher_view"]))
        self.episode_starts = list(snap["episode_starts"])
        self.obs = {k: v.copy() for k, v in snap["obs"].items()}
        for k in ("prev_action", "prev_applied"):
            getattr(self, k)[:] = snap[k]
