"""The MPC's own soil model, and its identification on line.

**The model soil** is a surrogate (soil/surrogate.py) built from the MPC's options alone (``--mpc.prior``,
``--mpc.cell``), never from the world's soil settings or preset. It knows the terrain's layout (where each tile's
sand and mud strips, rocks and bed are: a map) and is stepped after every real tick with the robot's link poses,
as a follower of the soil coupling, so its heightfield is what the model makes of the robot's own footsteps. Its
wrenches are never applied to the robot; they start the trials (the first tick's queued soil wrench).

**Per-robot parameters.** Each robot (environment) has eight scales, four per material (sand, mud): stiffness,
damping, friction, lateral, multiplying the prior's moduli, rate terms, shear strength and lateral coefficient
(soil/surrogate.py ``scale_material``). None of them changes the plastic surface a motion leaves (scaling the
three moduli together scales every pressure at a given penetration; the surface after flow is bottom + p_yield /
k_unload), so the follower's heightfield does not depend on the scales; one follower serves any estimate, and its
force on a foot is exactly linear in each scale given the others:

    F = sum over materials m of (a_m S_m + b_m D_m + f_m T_m + l_m L_m) + R

(3-vectors summed over the foot's sample points by the material under each: S the Bekker/elastic pressure at unit
stiffness, D the Bingham term at unit damping, T the Janosi-Hanamoto shear at unit friction (its pressure at the
current stiffness), L the lateral resistance at unit lateral scale, R suction, which no scale touches).

**Identification** (``--mpc.identify rls``): recursive least squares with forgetting on that linear model, one
8-parameter estimator per robot, updated every tick a foot presses the model's soil, from each foot's measured
soil force (3 components). The measurement is the world's soil wrench on the foot link with a per-foot gain error
and white noise (``--mpc.load-gain-error``, ``--mpc.load-noise``): it stands for a foot-force estimate from joint
torques, which on the G1 would need the rigid-body dynamics with accelerations (docs/mpc.md says why this
stand-in was chosen). The prior (scales 1, std ``--mpc.prior-std``) and the clip to [scale_min, scale_max]
bound an estimate made from few steps; a scale whose regressor never moves (sand's damping: sand has no Bingham
term; mud's friction: the prior's mud has no shear strength) stays at its prior. The estimate persists over a
robot's episodes (the same robot in the same world); a reset clears the heightfield only.

**Robust scoring** (``--mpc.robust-models M``): the trials are K x M x N worlds; model m of robot e uses e's
estimate times exp(spread (2m / (M - 1) - 1)) on its stiffness and damping scales.
"""

from __future__ import annotations

import copy
import json
from dataclasses import asdict, replace

import numpy as np

from softtrack.hashing import sha256_bytes
from softtrack.planner.config import MPCConfig
from softtrack.soil.surrogate import (
    SCALE_KINDS,
    SOIL_MATERIALS,
    SurrogateConfig,
    SurrogateMaterial,
    SurrogateSoil,
    load_materials,
    scale_material,
)

LOAD_STREAM = 0x6C6F6164  # "load": the foot-load measurement noise, apart from every other stream of the seed
CONTACT_N = 10.0
"""A foot presses the model's soil of a material when that material's unit-scale stiffness regressor exceeds this (N)."""
SCALES = tuple(f"{m}_{k}" for m in SOIL_MATERIALS for k in SCALE_KINDS)
"""The estimate's order: sand stiffness, damping, friction, lateral, then mud's."""
NK = len(SCALE_KINDS)
ROBUST_KINDS = np.array([k in ("stiffness", "damping") for k in SCALE_KINDS] * len(SOIL_MATERIALS))
"""The scales the robust set varies (the vertical response: what the planner's score is most sensitive to)."""


def whole_patch(spec):
    """A world over the whole patch (an MPM corridor's cut is the world's business, not the model's)."""
    from softtrack.terrain.geometry import PATCH_X, PATCH_Y

    return replace(spec, patch_x=PATCH_X, patch_y=PATCH_Y)


class SoilModel:
    """The MPC's model soil over the soil environments of a coupling (module docstring)."""

    def __init__(self, coupling, cfg: MPCConfig, dt: float, seed: int, keys=None):
        """``keys``: the stream key of each of the coupling's soil environments (EnvTask.stream_key): each robot's
        load-sensor error and noise are then its own (the same whatever runs beside it); None: one stream."""
        self.cfg, self.coupling = cfg, coupling
        prior, info = load_materials(cfg.prior)
        self.prior = {k: prior.get(k, SurrogateMaterial()) for k in SOIL_MATERIALS}
        self.identify = cfg.identify == "rls"
        scfg = SurrogateConfig(cell=cfg.cell, preset=cfg.prior, kernel="numpy" if self.identify else "warp")
        self.scfg = scfg
        worlds = [whole_patch(w) for w in coupling.soil.worlds]
        self.soil = SurrogateSoil(worlds, coupling.bodies, scfg, dt=dt)
        self.soil.keep_parts = self.identify
        if self.soil.prev_points is None:  # copied into the trials' Warp buffers before the first tick
            self.soil.prev_points = np.zeros((self.soil.n_envs, len(self.soil.owner), 3))
        n = self.n = self.soil.n_envs
        self.dt = dt
        npar = len(SCALES)
        self.theta = np.ones((n, npar))  # the estimate
        self.P = np.tile(np.eye(npar) * cfg.prior_std ** 2, (n, 1, 1))
        names = list(coupling.names)
        self.feet = np.array([names.index(f"{s}_ankle_roll_link") for s in ("left", "right")])
        owner = self.soil.owner
        self.foot_of_point = np.full(len(owner), -1)
        for f, b in enumerate(self.feet):
            self.foot_of_point[owner == b] = f
        keys = list(keys) if keys is not None else None
        if keys is None:
            rng = np.random.default_rng([int(seed), LOAD_STREAM])
            self.rngs = None
            self.rng = rng
            self.gain = 1.0 + rng.uniform(-cfg.load_gain_error, cfg.load_gain_error, (n, 2, 1))
        else:  # robot i: its sensor's gain error, then its noise, from (seed, its family and clip)
            self.rngs = [np.random.default_rng([int(seed), LOAD_STREAM, *k]) for k in keys]
            self.gain = 1.0 + np.stack([r.uniform(-cfg.load_gain_error, cfg.load_gain_error, (2, 1)) for r in self.rngs])
        self.contact_ticks = np.zeros((n, 2), np.int64)  # per robot, ticks with a foot on sand / on mud
        self.updates = np.zeros(n, np.int64)
        self.ticks = 0
        self._res_sq = np.zeros(n)
        self._res_n = np.zeros(n, np.int64)
        self.log: list[dict] = []
        self.prior_info = {k: v for k, v in info.items() if k in ("preset", "calibrated", "fitted_to")}
        self.soil.set_world_materials(np.arange(n), self.materials(np.ones(1)))
        self.hash = self.model_hash()
        coupling.followers.append(self)

    # ---- the estimate as materials ------------------------------------------------------------
    def scales(self) -> np.ndarray:
        """(N, 8) scales the model uses now: the estimate clipped to [scale_min, scale_max] (SCALES order)."""
        return np.clip(self.theta, self.cfg.scale_min, self.cfg.scale_max)

    def materials(self, multipliers: np.ndarray) -> list[dict[str, SurrogateMaterial]]:
        """Materials per group (m, robot) = m * N + robot: the estimate, its stiffness and damping times multiplier m."""
        sc = self.scales()
        out = []
        for mult in np.atleast_1d(multipliers):
            for e in range(self.n):
                s = np.where(ROBUST_KINDS, sc[e] * mult, sc[e])
                out.append({name: scale_material(self.prior[name], *s[NK * j:NK * (j + 1)])
                            for j, name in enumerate(SOIL_MATERIALS)})
        return out

    def model_hash(self) -> str:
        """SHA-256 of everything the model is built from: its options, the prior's materials, its scales now."""
        doc = {"mpc": asdict(self.cfg), "soil": asdict(self.scfg),
               "prior": {k: asdict(v) for k, v in self.prior.items()}, "scales": self.scales().round(12).tolist()}
        return sha256_bytes(json.dumps(doc, sort_keys=True).encode())

    # ---- the follower protocol (HostSoilCoupling.followers) ---------------------------------------
    def step(self, links, collider_mass=None) -> None:
        self.soil.step(links, collider_mass=collider_mass)
        self.ticks += 1
        if self.identify:
            self._identify()
            self.soil.set_world_materials(np.arange(self.n), self.materials(np.ones(1)))
        if self.ticks % int(round(1.0 / self.dt)) == 0:
            self._log()

    def retile(self, i: int, spec) -> None:
        self.soil.retile(i, whole_patch(spec))

    def reset(self, env_ids) -> None:
        self.soil.reset(env_ids)

    # ---- exact resume ----------------------------------------------------------------------------
    _STATE = ("theta", "P", "gain", "contact_ticks", "updates", "ticks", "_res_sq", "_res_n", "log")

    def snapshot(self) -> dict:
        rngs = [self.rng] if self.rngs is None else self.rngs
        return {"soil": self.soil.snapshot(), "rngs": [r.bit_generator.state for r in rngs],
                **{k: copy.deepcopy(getattr(self, k)) for k in self._STATE}}

    def restore(self, snap: dict) -> None:
        for k in self._STATE:
            setattr(self, k, copy.deepcopy(snap[k]))
        for r, st in zip([self.rng] if self.rngs is None else self.rngs, snap["rngs"], strict=True):
            r.bit_generator.state = st
        self.soil.restore(snap["soil"])
        self.soil.set_world_materials(np.arange(self.n), self.materials(np.ones(1)))

    # ---- identification ------------------------------------------------------------------------
    def regressors(self) -> tuple[np.ndarray, np.ndarray]:
        """From the follower's last tick: (phi (N, 2 feet, 3 axes, 8) unit-scale regressors, rest (N, 2 feet, 3)),
        each foot's soil force = phi . theta + rest (module docstring)."""
        parts = self.soil.force_parts
        mat = parts["material"]
        base = np.where(mat > 0, (mat - 1) % len(SOIL_MATERIALS), -1)  # 0 sand, 1 mud, -1 none
        sc = self.scales()
        phi = np.zeros((self.n, 2, 3, len(SCALES)))
        rest = np.zeros((self.n, 2, 3))
        for f in range(2):
            on = self.foot_of_point == f
            rest[:, f] = parts["rest"][:, on].sum(axis=1)
            for m in range(len(SOIL_MATERIALS)):
                sel = (on[None, :] & (base == m))[..., None]
                for k, kind in enumerate(SCALE_KINDS):
                    j = NK * m + k
                    phi[:, f, :, j] = np.where(sel, parts[kind], 0.0).sum(axis=1) / sc[:, j, None]
        return phi, rest

    def measured_loads(self) -> np.ndarray:
        """(N, 2 feet, 3) each foot's soil force as the robot measures it (the world's soil wrench, noisy)."""
        W = self.coupling.last_wrench  # (n_soil_envs, B, 6) of this tick, same order as the model's worlds
        true = W[:, self.feet, 0:3]
        noise = (self.rng.standard_normal(true.shape) if self.rngs is None else
                 np.stack([r.standard_normal(true.shape[1:]) for r in self.rngs]))
        return true * self.gain + self.cfg.load_noise * noise

    def _identify(self) -> None:
        cfg = self.cfg
        phi, rest = self.regressors()
        y = self.measured_loads()
        r = cfg.id_noise ** 2
        lam = cfg.forgetting
        stiff = phi[:, :, 2, 0::NK]  # (N, 2 feet, materials): the vertical pressure term at unit stiffness
        self.contact_ticks += (stiff > CONTACT_N).any(axis=1)
        for f in range(2):
            active = stiff[:, f].sum(axis=1) > CONTACT_N
            if not active.any():
                continue
            for ax in (2, 0, 1):  # the vertical, then the two horizontal components: three scalar updates
                h = phi[:, f, ax]
                Ph = np.einsum("nij,nj->ni", self.P, h)
                s = np.einsum("ni,ni->n", h, Ph) + r
                K = Ph / s[:, None]
                err = y[:, f, ax] - rest[:, f, ax] - np.einsum("ni,ni->n", h, self.theta)
                upd = active[:, None]
                self.theta = np.where(upd, self.theta + K * err[:, None], self.theta)
                P_new = self.P - np.einsum("ni,nj->nij", K, Ph)
                if ax == 2:  # forget once per loaded foot and tick
                    P_new = P_new / lam
                P_new = 0.5 * (P_new + np.transpose(P_new, (0, 2, 1)))
                self.P = np.where(upd[:, :, None], P_new, self.P)
                if ax == 2:
                    self.updates += active
                    self._res_sq += np.where(active, err ** 2, 0.0)
                    self._res_n += active
        # the estimate stays within the bounds the model uses (no wind-up outside them)
        self.theta = np.clip(self.theta, cfg.scale_min, cfg.scale_max)

    def _log(self) -> None:
        rms = np.sqrt(self._res_sq / np.maximum(self._res_n, 1))
        self.log.append({"t_s": round(self.ticks * self.dt, 6), "scales": self.scales().round(5).tolist(),
                         "contact_s": (self.contact_ticks * self.dt).round(4).tolist(),
                         "updates": self.updates.tolist(),
                         "load_residual_rms_n": np.where(self._res_n > 0, rms, np.nan).round(3).tolist()})
        self._res_sq[:] = 0.0
        self._res_n[:] = 0

    # ---- the trials ----------------------------------------------------------------------------
    def multipliers(self, models: int) -> np.ndarray:
        if models == 1:
            return np.ones(1)
        return np.exp(self.cfg.robust_spread * np.linspace(-1.0, 1.0, models))

    def trial_soil(self, copies: int, models: int) -> SurrogateSoil:
        """The trials' soil: ``copies`` copies of every model world (Warp kernel), copy c of robot i using model
        c % models of that robot (fill it with ``fill``)."""
        soil = SurrogateSoil(self.soil.worlds * copies, self.soil.bodies, replace(self.scfg, kernel="warp"), self.dt)
        self._models = models
        self._trial_groups = np.array([(c % models) * self.n + i for c in range(copies) for i in range(self.n)])
        soil.set_world_materials(self._trial_groups, self.materials(self.multipliers(models)))
        return soil

    def fill(self, trial: SurrogateSoil) -> None:
        """Every trial world takes its robot's model state (heightfield etc.) and current scales."""
        trial.set_world_materials(self._trial_groups, self.materials(self.multipliers(self._models)))
        trial.load_from(self.soil)

    def pending_wrench(self) -> np.ndarray:
        """(N soil envs, B, 6): the model's soil wrench of the last tick (the trials' first queued wrench)."""
        return self.soil.wrench

    def summary(self) -> dict:
        cfg = self.cfg
        return {"model_soil": f"surrogate, prior {cfg.prior}, per-robot scales "
                              f"({'identified on line (RLS)' if self.identify else 'fixed at the prior'})",
                "model_prior": self.prior_info, "model_sha256_t0": self.hash, "model_sha256_end": self.model_hash(),
                "model_soil_ticks": self.ticks,
                "model_soil_max_sinkage_m": float((self.soil.surface0 - self.soil.height).max()) if self.n else 0.0,
                "scale_names": list(SCALES), "scales_end": self.scales().round(5).tolist(),
                "contact_s": (self.contact_ticks * self.dt).round(4).tolist(),
                "identification_log": self.log}
