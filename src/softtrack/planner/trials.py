"""The planner's trial environments: K exact copies of every real environment, stepped as the K*N
environments of one batched MuJoCo host (and one batched surrogate soil).

Trial ``j = k * N + e`` is copy ``k`` of real environment ``e``. ``load`` clones everything the next
steps read from the real loop: the MuJoCo integration state (mj_getState / mj_setState, with the PD
targets and the soil wrenches queued for the next tick), the surrogate's state (heightfield, shear,
elastic layer, previous sample points), the reference frame and placement offset, the episode age
and the sustained-height counter of the anchor termination. The teacher is stateless apart from
its previous action, which sits in the observation and is cloned with it.

On a soil that is not cloned into trial worlds (Newton MPM: K copies of every material world per control step
would cost K MPM solves; its snapshot serves resume points only) the trials run on a
**model soil**: a surrogate (``model_preset``, else the calibrated default) over the same tiles that the
coupling steps after every real tick with the real robot's link states, moves and resets with the real
worlds, and whose wrenches are thrown away (``ModelSoil``). Its heightfield is then what the surrogate
would have made of the robot's actual footsteps; the trials start from it, not from the MPM state. This
is the model-error test of a planner acting in MPM: the trials no longer match the real next state.

Trials are noise-free (section 6's observation corruption stays in the real environment), hold the
reference's last frame past a clip's end, and never reset: a failed trial keeps stepping and is
scored as failed. ``step`` returns each trial's score for that step (section 7's pelvis tracking
kernels, or the failure penalty once a section 8 criterion has fired).
"""

from __future__ import annotations

import numpy as np

from softtrack.env.core import write_teacher_observation
from softtrack.env.observations import gravity_in_body
from softtrack.env.rewards import KernelWidths
from softtrack.env.terminations import AnchorPosTermination, anchor_ori_error_sq, anchor_ori_full, tile_boundary
from softtrack.host.mujoco_host import MujocoHost
from softtrack.planner.config import PlannerConfig, PlannerInputError
from softtrack.planner.model import whole_patch
from softtrack.teacher import OBS_CLIP, OBS_SIZE, CanonicalView
from softtrack.teacher import OBS_SLICES as S


class ModelSoil:
    """A surrogate stepped beside a soil the planner cannot clone (a follower of HostSoilCoupling): the
    same worlds (each over the whole patch, so an MPM corridor's cut becomes the strips' x range), the
    same link states every tick, the same moves and resets; its wrenches are not applied."""

    def __init__(self, real_soil, bodies, preset: str | None, dt: float):
        from softtrack.soil.surrogate import REFERENCE_PRESET, SurrogateConfig, SurrogateSoil

        self.preset = preset or REFERENCE_PRESET
        self.soil = SurrogateSoil([whole_patch(w) for w in real_soil.worlds], bodies,
                                  SurrogateConfig(preset=self.preset), dt=dt)
        self.steps = 0

    def step(self, links, collider_mass=None) -> None:
        self.soil.step(links, collider_mass=collider_mass)
        self.steps += 1

    def retile(self, i: int, spec) -> None:
        self.soil.retile(i, whole_patch(spec))

    def reset(self, env_ids) -> None:
        self.soil.reset(env_ids)

    def summary(self) -> dict:
        """What the model soil was and how far the real feet pressed it (its deepest cell, m)."""
        s = self.soil
        return {"model_soil": f"surrogate preset {self.preset}, stepped beside the real soil along the real motion",
                "model_soil_ticks": self.steps,
                "model_soil_max_sinkage_m": float((s.surface0 - s.height).max()) if s.n_envs else 0.0}


class TrialWorld:
    """K copies of the N real environments of an evaluation loop (eval.rollout.TrackingRunner or
    anything with its ``host``, ``coupling``, ``core``, ``refs`` and observation indices)."""

    def __init__(self, runner, copies: int, cfg: PlannerConfig = PlannerConfig(), soil_model=None, models: int = 1):
        """``soil_model``: the MPC's own model soil (planner/model.py) in place of the world's soil: the trials then
        never see the world's soil state; ``models``: how many of the copies are model variants of one candidate
        (robust scoring: copy c uses model c % models)."""
        host, coupling = runner.host, runner.coupling
        if not isinstance(host, MujocoHost):
            raise PlannerInputError("the planner's trials run on the CPU MuJoCo host only (--host mujoco)")
        self.runner, self.cfg = runner, cfg
        self.n, self.k = n, k = host.n_envs, int(copies)
        self.src = np.tile(np.arange(n), k)
        self.host = host.replica(self.src)
        self.coupling = None
        self.model: ModelSoil | None = None
        self.soil_model = soil_model
        if coupling is not None and soil_model is not None:
            from softtrack.soil.coupling import HostSoilCoupling

            envs = [c * n + e for c in range(k) for e in coupling.soil_envs]
            self.coupling = HostSoilCoupling(self.host, soil_model.trial_soil(k, models), envs, coupling.bodies,
                                             collider_mass=coupling.collider_mass)
            self.host.on_tick = self.coupling
        elif coupling is not None:
            soil = coupling.soil
            if not hasattr(soil, "replica"):  # MPM: plan on a surrogate that follows it (module docstring)
                self.model = ModelSoil(soil, coupling.bodies, cfg.model_preset, host.dt)
                coupling.followers.append(self.model)
                soil = self.model.soil
            from softtrack.soil.coupling import HostSoilCoupling

            trial_soil = soil.replica(k)
            if cfg.model_preset is not None and self.model is None:
                from softtrack.soil.surrogate import load_materials

                trial_soil.set_materials(load_materials(cfg.model_preset)[0])
            envs = [c * n + e for c in range(k) for e in coupling.soil_envs]
            self.coupling = HostSoilCoupling(self.host, trial_soil, envs, coupling.bodies,
                                             collider_mass=coupling.collider_mass)
            self.host.on_tick = self.coupling
        core = runner.core
        self.core, self.refs = core, runner.refs
        self.term = AnchorPosTermination(n * k, core.term_cfg)
        self.obs = np.zeros((n * k, OBS_SIZE), np.float32)
        view = getattr(runner, "teacher_view", None)
        self.view = (view or CanonicalView(n)).replica(self.src)  # the teacher's view of every trial
        self.prev_action = self.obs[:, S["actions"]]
        self.frame = np.zeros(n * k, np.int64)
        self.age_steps = np.zeros(n * k, np.int64)
        self.failed = np.zeros(n * k, bool)
        self.failed_at = np.full(n * k, -1, np.int64)
        self._proprio_idx, self._proprio_offset = runner._proprio_idx, runner._proprio_offset
        self.torso_id = runner.torso_id
        w = KernelWidths()
        self._xy, self._z, self._v, self._ori = w.anchor_xy ** 2, w.anchor_z ** 2, w.pelvis_xy_vel ** 2, w.anchor_ori ** 2
        self.t = 0

    def load(self, estimate=None) -> None:
        """Every trial takes its real environment's exact state (see the module docstring); with ``estimate``
        ((qpos, qvel, over_s) of the N environments: the MPC's state estimate and its own sustained-height
        counter) the trials start from that instead, with no solver warm start, on the MPC's model soil."""
        r, src = self.runner, self.src
        if estimate is None:
            self.host.load_from(r.host, src)
        else:
            qpos, qvel, _ = estimate
            pending = np.zeros((self.n, r.host.model.nbody, 6))
            if self.soil_model is not None and r.coupling is not None:
                rc = r.coupling
                pending[np.asarray(rc.soil_envs)[:, None], rc.body_ids[None, :]] = self.soil_model.pending_wrench()
            self.host.load_estimate(r.host, src, qpos, qvel, pending)
        if self.coupling is not None:
            if self.soil_model is not None:
                self.soil_model.fill(self.coupling.soil)
            else:
                self.coupling.soil.load_from(self.model.soil if self.model is not None else r.coupling.soil)
        core = self.core
        self.clip = core.clip_of[src]
        self.last = core.last[src]
        self.frame[:] = core.frame[src]
        self.age_steps[:] = core.ep_steps[src]
        self.ref_offset = core.ref_offset[src]
        self.tile_lo, self.tile_hi = core.tile_lo[src], core.tile_hi[src]
        self.term.over_s[:] = (core.anchor_term.over_s if estimate is None else estimate[2])[src]
        self.prev_action[:] = r.prev_action[src]
        if getattr(r, "teacher_view", None) is not None:
            self.view.load_from(r.teacher_view, src)  # its histories as the real environment's teacher saw them
        self.failed[:] = False
        self.failed_at[:] = -1
        self.host.diverged[:] = False
        self.t = 0

    def rows(self) -> np.ndarray:
        """Reference rows of the trials' current frames, held at each clip's last frame."""
        return self.refs.offset[self.clip] + np.minimum(self.frame, self.last)

    def observation(self) -> np.ndarray:
        """The teacher's 154 values of every trial, noise-free, built as the evaluation loop builds them."""
        b, rows = self.host.buffers, self.rows()
        torso = b["xmat"][:, self.torso_id].reshape(-1, 3, 3)
        return write_teacher_observation(
            self.obs, b["qstate"][:, self._proprio_idx] - self._proprio_offset, self.refs.command[rows],
            np.einsum("nki,nkj->nij", torso, self.refs.torso_rot_2col[rows]).reshape(-1, 6))

    def teacher_input(self) -> np.ndarray:
        """The teacher's own input for every trial: its view (pushed once per trial step) of the noise-free
        observation."""
        if self.view.canonical_only:
            return self.observation()
        q = self.host.buffers["qpos"][:, 3:7]
        rows = self.rows()
        return self.view.observe(self.observation(), q, gravity_in_body(q), self.refs, rows,
                                 self.refs.offset[self.clip] + self.last)

    def step(self, action: np.ndarray) -> np.ndarray:
        """One control step of every trial; returns each trial's score for it."""
        b = self.host.step(action)
        np.minimum(np.maximum(action, -OBS_CLIP), OBS_CLIP, out=self.prev_action, casting="unsafe")
        self.frame += 1
        self.age_steps += 1
        self.t += 1
        refs, rows, cfg, dt = self.refs, self.rows(), self.cfg, self.host.control_dt
        root_p, root_q, root_v = b["qpos"][:, 0:3], b["qpos"][:, 3:7], b["qvel"][:, 0:3]
        ref_p, ref_q = refs.root_pos[rows] + self.ref_offset, refs.root_quat[rows]
        fail = self.term(root_p, ref_p, self.age_steps * dt, dt) | anchor_ori_full(root_q, ref_q, self.core.term_cfg)
        if self.host.diverged.any():  # a trial MuJoCo found unstable (and reset): a failure, never a score
            fail |= self.host.diverged
            self.host.diverged[:] = False
        if self.core.placer is not None:
            fail |= tile_boundary(root_p[:, :2], self.tile_lo, self.tile_hi)
        new = fail & ~self.failed
        self.failed_at[new] = self.t
        self.failed |= fail
        d = root_p - ref_p
        dv = root_v[:, :2] - refs.root_vel[rows][:, :2]
        score = (cfg.xy_weight * np.exp(-(d[:, 0] ** 2 + d[:, 1] ** 2) / self._xy)
                 + cfg.height_weight * np.exp(-d[:, 2] ** 2 / self._z)
                 + cfg.velocity_weight * np.exp(-(dv ** 2).sum(1) / self._v))
        if cfg.orientation_weight:
            score = score + cfg.orientation_weight * np.exp(-anchor_ori_error_sq(root_q, ref_q) / self._ori)
        return np.where(self.failed, -cfg.failure_penalty, score)
