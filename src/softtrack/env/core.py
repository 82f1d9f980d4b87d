"""The environment core that training and evaluation share: N environments on one host (and soil),
each tracking a reference clip from a start frame, placed on a tile of its terrain family.

The core owns what both loops must do the same way: putting an environment at its reference state
on a free tile (the placement offset applied to robot and reference alike, report section 8), the
control step's frame and episode counters, the terminations (section 8) and the reference rows of
the current frames. What differs stays with the loop that needs it: training (env.TrackingEnv)
samples clips and phases and computes rewards and observation groups; evaluation
(eval.rollout.TrackingRunner) restarts each clip at time zero and logs what its metrics need.

``write_teacher_observation`` is the one builder of the teacher's 154 values from the layout in
``softtrack.teacher.OBS_SLICES``.
"""

from __future__ import annotations

import math

import numpy as np

from softtrack.env.reference import reference_state
from softtrack.env.terminations import (
    AnchorPosTermination,
    EpisodeEnd,
    TerminationConfig,
    anchor_ori_full,
    episode_time_limit,
    resolve,
    tile_boundary,
    time_out,
)
from softtrack.host.mujoco_host import MujocoHost, ResetNoise
from softtrack.soil.setup import move_to_tile, set_host_tile
from softtrack.teacher import OBS_CLIP, OBS_PROPRIO
from softtrack.teacher import OBS_SLICES as S
from softtrack.terrain.geometry import bed_for_depth


def write_teacher_observation(obs: np.ndarray, proprio: np.ndarray, command: np.ndarray, ref_ori: np.ndarray,
                              noise: dict | None = None) -> np.ndarray:
    """Fill the teacher's observation ``obs`` (N, 154) float32 in place, except its ``actions`` slice
    (the previous raw action, which the caller keeps there), then clip it to +-100.

    ``proprio``: (N, 61) base_ang_vel, dof_pos - default, dof_vel; ``command``: (N, 58) reference
    joint angles then velocities; ``ref_ori``: (N, 6) motion_ref_ori_b. ``noise``: section 6's
    corruption to add after the float32 write (keys base_ang_vel, joint_pos, joint_vel, anchor_ori),
    or None when the inputs are already corrupted (or clean)."""
    obs[:, OBS_PROPRIO] = proprio
    obs[:, S["motion_command"]] = command
    obs[:, S["motion_ref_ori_b"]] = ref_ori
    if noise is not None:
        obs[:, S["base_ang_vel"]] += noise["base_ang_vel"]
        obs[:, S["dof_pos"]] += noise["joint_pos"]
        obs[:, S["dof_vel"]] += noise["joint_vel"]
        obs[:, S["motion_ref_ori_b"]] += noise["anchor_ori"]
    np.maximum(obs, -OBS_CLIP, out=obs)
    return np.minimum(obs, OBS_CLIP, out=obs)


class EnvCore:
    """Episode state of N environments over one host: clip, frame, placement and terminations.

    ``clips`` are the reference tables' clips (``refs`` was built from them); ``clip_of[e]`` names
    environment e's. ``placer`` None: no placement (flat rigid ground at the origin, no tile bound).
    """

    def __init__(self, host: MujocoHost, coupling, placer, families: list[str], clips, refs,
                 term_cfg: TerminationConfig, depth: float):
        n = len(families)
        self.host, self.coupling, self.placer, self.families = host, coupling, placer, families
        self.clips, self.refs, self.term_cfg, self.depth, self.n = clips, refs, term_cfg, depth, n
        self.clip_of = np.zeros(n, np.int64)
        self.frame = np.zeros(n, np.int64)
        self.ep_steps = np.zeros(n, np.int64)
        self.last = np.zeros(n, np.int64)  # last frame of each environment's clip
        self.ref_offset = np.zeros((n, 3))
        self.tile_lo, self.tile_hi = np.full((n, 2), -np.inf), np.full((n, 2), np.inf)
        self.anchor_term = AnchorPosTermination(n, term_cfg)
        limit = term_cfg.episode_time_limit_s
        self.limit_steps = int(round(limit / host.control_dt)) if math.isfinite(limit) else np.iinfo(np.int64).max

    def place(self, e: int, clip: int, start: int, reset_noise: ResetNoise | None, rng: np.random.Generator) -> None:
        """Environment ``e`` starts clip ``clip`` at frame ``start``: on a free tile of its family (the
        same XY offset for robot and reference), its soil world moved there and reset, the robot at
        the reference state (with ``reset_noise`` drawn from ``rng``, if any)."""
        c = self.clips[clip]
        self.clip_of[e], self.frame[e], self.ep_steps[e] = clip, start, 0
        self.last[e] = self.refs.last[clip]
        self.anchor_term.reset([e])
        state = reference_state(c, start)
        if self.placer is not None:
            dxy, tile, _ = self.placer(e, self.families[e], c.root_pos[:, :2], start, c.fps)
            self.ref_offset[e, :2] = dxy
            self.tile_lo[e], self.tile_hi[e] = tile.walkable_lo, tile.walkable_hi
            state.root_pos = state.root_pos + self.ref_offset[e]
            move_to_tile(self.host, self.coupling, e, tile, self.depth, path_xy=c.root_pos[start:, :2] + dxy)
        elif self.coupling is not None:
            self.coupling.reset(e)
        self.host.reset([e], state, reset_noise, rng)

    # ---- exact resume: everything a later step depends on, host, placement and soil included ---------
    STATE = ("clip_of", "frame", "ep_steps", "ref_offset", "tile_lo", "tile_hi")

    def snapshot(self) -> dict:
        """The episode state, the host's, the placer's and the soil's (NotImplementedError where a soil
        backend cannot snapshot its state: MPM on a sparse grid or with GIMP)."""
        snap = {k: getattr(self, k).copy() for k in self.STATE}
        snap["anchor_over_s"] = self.anchor_term.over_s.copy()
        snap["host"] = self.host.snapshot()
        snap["placer"] = None if self.placer is None else self.placer.snapshot()
        snap["coupling"] = None if self.coupling is None else self.coupling.snapshot()
        return snap

    def restore(self, snap: dict) -> None:
        if self.placer is not None:
            self.placer.restore(snap["placer"])
            if self.host.has_tiles:  # each environment back on its snapshot tile before its state is restored
                bed = bed_for_depth(self.depth)
                for e, tile in self.placer.tile_of.items():
                    set_host_tile(self.host, e, tile, bed)
        self.host.restore(snap["host"])
        self.anchor_term.over_s[:] = snap["anchor_over_s"]
        for k in self.STATE:
            getattr(self, k)[:] = snap[k]
        self.last[:] = self.refs.last[self.clip_of]
        if self.coupling is not None:
            self.coupling.restore(snap["coupling"])

    def rows(self, frame: np.ndarray | None = None) -> np.ndarray:
        """Rows of the reference tables at the environments' current frames (or ``frame``)."""
        return self.refs.offset[self.clip_of] + (self.frame if frame is None else frame)

    def advance(self, action: np.ndarray) -> dict:
        """One control step of every environment (the host's four ticks, soil exchanged after each);
        returns the host's state buffers."""
        b = self.host.step(action)
        self.frame += 1
        self.ep_steps += 1
        return b

    def ends(self, root_pos, root_quat, ref_pos, ref_quat, always: bool = True) -> tuple[dict, EpisodeEnd | None]:
        """Section 8's terminations after a step: the failure criteria and how each episode ended.
        With ``always`` False the EpisodeEnd is None when no episode ended (the evaluation loop's
        shortcut)."""
        age = self.ep_steps * self.host.control_dt
        anchor = self.anchor_term(root_pos, ref_pos, age, self.host.control_dt)
        ori = anchor_ori_full(root_quat, ref_quat, self.term_cfg)
        criteria = {"anchor_pos": anchor, "anchor_ori_full": ori}
        failed = anchor | ori
        if self.placer is not None:
            criteria["tile_boundary"] = boundary = tile_boundary(root_pos[:, :2], self.tile_lo, self.tile_hi)
            failed = failed | boundary
        if not always and not (failed | (self.frame >= self.last) | (self.ep_steps >= self.limit_steps)).any():
            return criteria, None
        end = resolve(criteria, time_out(self.frame, self.last),
                      episode_time_limit(self.ep_steps, self.host.control_dt, self.term_cfg))
        return criteria, end
