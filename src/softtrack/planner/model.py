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

**Multiple-model identification** (``--mpc.identify bank``): a bank of soil *forms*, each the prior with some of its
optional terms switched off per material (``--mpc.bank-terms``: the shear relaxation ``relax_K`` and the finite-
layer floor term ``floor_length``; every subset, per material, so 4 x 4 = 16 forms with both), built from the
prior alone. Each form has its own follower world per robot and its own 8-scale RLS (the same linear model: no
scale changes a form's heightfield); the forms' posterior weights come from their RLS innovations (the Gaussian
likelihood of each foot's measured load, with the RLS's forgetting), and the trials run on the most probable
form with its scales. A scale cannot turn a term off (it multiplies, and relax_K, floor_length are not scaled),
which is why the bank holds forms rather than more scales.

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


def bank_forms(prior: dict[str, SurrogateMaterial], terms) -> list[tuple[str, dict[str, SurrogateMaterial]]]:
    """The bank: (name, materials) of every form the prior makes with some of ``terms`` (BANK_TERMS) switched off
    per material, the prior itself first. A term the prior's material lacks gives no new form."""
    import itertools

    per = {}
    for name in SOIL_MATERIALS:
        m = prior[name]
        have = [t for t in terms if getattr(m, BANK_TERMS[t]) != 0]
        per[name] = [(tuple(off), replace(m, **{BANK_TERMS[t]: 0.0 for t in off}))
                     for k in range(len(have) + 1) for off in itertools.combinations(have, k)]
    out = []
    for combo in itertools.product(*(per[n] for n in SOIL_MATERIALS)):
        label = ", ".join(f"{n} without {' and '.join(off)}" for n, (off, _) in zip(SOIL_MATERIALS, combo) if off)
        out.append((label or "the prior", {n: m for n, (_, m) in zip(SOIL_MATERIALS, combo)}))
    return out


BANK_TERMS = {"relax": "relax_K", "floor": "floor_length"}
"""The optional terms of the surrogate a bank form may switch off (--mpc.bank-terms), and their parameters."""


def whole_patch(spec):
    """A world over the whole patch (an MPM corridor's cut is the world's business, not the model's)."""
    from softtrack.terrain.geometry import PATCH_X, PATCH_Y

    return replace(spec, patch_x=PATCH_X, patch_y=PATCH_Y)


class _Tiled:
    """Link states repeated for every form of the bank (world j * n + e is robot e under form j)."""

    def __init__(self, links, copies: int):
        self.pos = np.tile(links.pos, (copies, 1, 1))
        self.quat = np.tile(links.quat, (copies, 1, 1))


class SoilModel:
    """The MPC's model soil over the soil environments of a coupling (module docstring)."""

    def __init__(self, coupling, cfg: MPCConfig, dt: float, seed: int, keys=None):
        """``keys``: the stream key of each of the coupling's soil environments (EnvTask.stream_key): each robot's
        load-sensor error and noise are then its own (the same whatever runs beside it); None: one stream."""
        self.cfg, self.coupling = cfg, coupling
        prior, info = load_materials(cfg.prior)
        self.prior = {k: prior.get(k, SurrogateMaterial()) for k in SOIL_MATERIALS}
        self.identify = cfg.identify in ("rls", "bank")
        self.forms = bank_forms(self.prior, cfg.bank_terms) if cfg.identify == "bank" else [("the prior", self.prior)]
        J = self.J = len(self.forms)
        scfg = SurrogateConfig(cell=cfg.cell, preset=cfg.prior, kernel="numpy" if self.identify else "warp")
        self.scfg = scfg
        worlds = [whole_patch(w) for w in coupling.soil.worlds]
        n = self.n = len(worlds)
        # the followers: world j * n + e is robot e under form j (J = 1 unless a bank)
        self.soil = SurrogateSoil(worlds * J, coupling.bodies, scfg, dt=dt)
        self.soil.keep_parts = self.identify
        if self.soil.prev_points is None:  # copied into the trials' Warp buffers before the first tick
            self.soil.prev_points = np.zeros((self.soil.n_envs, len(self.soil.owner), 3))
        # what the trials load: each robot's world under its most probable form (the follower itself if one form)
        self.view = self.soil if J == 1 else SurrogateSoil(worlds, coupling.bodies, replace(scfg, kernel="numpy"), dt)
        if self.view.prev_points is None:
            self.view.prev_points = np.zeros((n, len(self.soil.owner), 3))
        self.dt = dt
        npar = len(SCALES)
        self.theta = np.ones((J * n, npar))  # the estimate, per form and robot
        self.P = np.tile(np.eye(npar) * cfg.prior_std ** 2, (J * n, 1, 1))
        self.logw = np.zeros((J, n))  # the forms' log posterior weights per robot (uniform prior)
        self.chosen = np.zeros(n, np.int64)  # per robot the form the trials use (0: the prior)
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
        self._set_follower_materials()
        self._select()
        self.hash = self.model_hash()
        coupling.followers.append(self)

    # ---- the estimate as materials ------------------------------------------------------------
    def _rows(self) -> np.ndarray:
        """(N,) each robot's row of the estimate (its chosen form's)."""
        return self.chosen * self.n + np.arange(self.n)

    def scales(self) -> np.ndarray:
        """(N, 8) scales the model uses now (each robot's chosen form's): the estimate clipped to [scale_min,
        scale_max] (SCALES order)."""
        return np.clip(self.theta[self._rows()], self.cfg.scale_min, self.cfg.scale_max)

    def _scaled(self, form: int, s: np.ndarray) -> dict[str, SurrogateMaterial]:
        base = self.forms[form][1]
        return {name: scale_material(base[name], *s[NK * j:NK * (j + 1)]) for j, name in enumerate(SOIL_MATERIALS)}

    def materials(self, multipliers: np.ndarray) -> list[dict[str, SurrogateMaterial]]:
        """Materials per group (m, robot) = m * N + robot: the robot's chosen form at its estimate, its stiffness and
        damping times multiplier m."""
        sc = self.scales()
        return [self._scaled(int(self.chosen[e]), np.where(ROBUST_KINDS, sc[e] * mult, sc[e]))
                for mult in np.atleast_1d(multipliers) for e in range(self.n)]

    def _set_follower_materials(self) -> None:
        sc = np.clip(self.theta, self.cfg.scale_min, self.cfg.scale_max)
        self.soil.set_world_materials(np.arange(self.J * self.n),
                                      [self._scaled(j, sc[j * self.n + e]) for j in range(self.J) for e in range(self.n)])

    def _select(self) -> None:
        """Each robot's most probable form (ties: the lower index, the prior first); the view takes its world."""
        self.chosen = np.argmax(self.logw, axis=0)
        if self.J == 1:
            return
        v, s, rows = self.view, self.soil, self._rows()
        for k in ("height", "shear_j", "elastic", "fresh", "wrench", "force_norm"):
            getattr(v, k)[...] = getattr(s, k)[rows]
        v.prev_points = s.prev_points[rows].copy() if s.prev_points is not None else None
        v.tick = s.tick
        v.set_world_materials(np.arange(self.n), self.materials(np.ones(1)))

    def posterior(self) -> np.ndarray:
        """(J, N) the forms' posterior weights per robot."""
        w = np.exp(self.logw - self.logw.max(axis=0, keepdims=True))
        return w / w.sum(axis=0, keepdims=True)

    def model_hash(self) -> str:
        """SHA-256 of everything the model is built from: its options, the prior's materials (and the bank's forms),
        its scales now."""
        doc = {"mpc": asdict(self.cfg), "soil": asdict(self.scfg),
               "prior": {k: asdict(v) for k, v in self.prior.items()}, "scales": self.scales().round(12).tolist()}
        if self.J > 1:
            doc["forms"] = [[name, {k: asdict(v) for k, v in m.items()}] for name, m in self.forms]
        return sha256_bytes(json.dumps(doc, sort_keys=True).encode())

    # ---- the follower protocol (HostSoilCoupling.followers) ---------------------------------------
    def step(self, links, collider_mass=None) -> None:
        J = self.J
        self.soil.step(links if J == 1 else _Tiled(links, J),
                       collider_mass=None if collider_mass is None or J == 1 else np.tile(collider_mass, (J, 1)))
        self.ticks += 1
        if self.identify:
            self._identify()
            self._set_follower_materials()
            self._select()
        if self.ticks % int(round(1.0 / self.dt)) == 0:
            self._log()

    def retile(self, i: int, spec) -> None:
        for j in range(self.J):
            self.soil.retile(j * self.n + i, whole_patch(spec))
        if self.view is not self.soil:
            self.view.retile(i, whole_patch(spec))
            self.view.set_world_materials(np.arange(self.n), self.materials(np.ones(1)))

    def reset(self, env_ids) -> None:
        ids = np.atleast_1d(env_ids)
        self.soil.reset(np.concatenate([j * self.n + ids for j in range(self.J)]))
        if self.view is not self.soil:
            self.view.reset(ids)

    # ---- exact resume ----------------------------------------------------------------------------
    _STATE = ("theta", "P", "logw", "chosen", "gain", "contact_ticks", "updates", "ticks", "_res_sq", "_res_n", "log")

    def snapshot(self) -> dict:
        rngs = [self.rng] if self.rngs is None else self.rngs
        return {"soil": self.soil.snapshot(), "rngs": [r.bit_generator.state for r in rngs],
                **{k: copy.deepcopy(getattr(self, k)) for k in self._STATE}}

    def restore(self, snap: dict) -> None:
        for k in self._STATE:
            if k in snap:  # logw, chosen: absent from a snapshot of before the bank (one form then)
                setattr(self, k, copy.deepcopy(snap[k]))
        for r, st in zip([self.rng] if self.rngs is None else self.rngs, snap["rngs"], strict=True):
            r.bit_generator.state = st
        self.soil.restore(snap["soil"])
        if self.view is not self.soil:  # the view's tiles are the followers' (its state comes with _select)
            v, src, n = self.view, self.soil, self.n
            v.worlds = list(src.worlds[:n])
            v.offset[...], v.bed[...] = src.offset[:n], src.bed[:n]
            v.mat[...] = src._base_materials()[:n]
            if v.groups is not None:
                v._group_rows(range(n))
        self._set_follower_materials()
        self._select()

    # ---- identification ------------------------------------------------------------------------
    def regressors(self) -> tuple[np.ndarray, np.ndarray]:
        """From the followers' last tick: (phi (J N, 2 feet, 3 axes, 8) unit-scale regressors, rest (J N, 2 feet, 3)),
        each foot's soil force under form j = phi . theta + rest (module docstring); world j * N + e."""
        parts = self.soil.force_parts
        mat = parts["material"]
        base = np.where(mat > 0, (mat - 1) % len(SOIL_MATERIALS), -1)  # 0 sand, 1 mud, -1 none
        sc = np.clip(self.theta, self.cfg.scale_min, self.cfg.scale_max)
        W = self.J * self.n
        phi = np.zeros((W, 2, 3, len(SCALES)))
        rest = np.zeros((W, 2, 3))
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
        J, n = self.J, self.n
        phi, rest = self.regressors()
        y = np.tile(self.measured_loads(), (J, 1, 1))  # one measurement, every form
        r = cfg.id_noise ** 2
        lam = cfg.forgetting
        stiff = phi[:, :, 2, 0::NK]  # (J N, 2 feet, materials): the vertical pressure term at unit stiffness
        pressed = (stiff > CONTACT_N).reshape(J, n, 2, -1).any(axis=0)  # (N, 2 feet, materials), by any form
        self.contact_ticks += pressed.any(axis=1)
        for f in range(2):
            active = stiff[:, f].sum(axis=1) > CONTACT_N  # (J N,): form j's model of robot e has this foot loaded
            judged = np.tile(active.reshape(J, n).any(axis=0), J)  # any form: every form's likelihood counts
            if not judged.any():
                continue
            loglik = np.zeros(J * n)
            for ax in (2, 0, 1):  # the vertical, then the two horizontal components: three scalar updates
                h = phi[:, f, ax]
                Ph = np.einsum("nij,nj->ni", self.P, h)
                s = np.einsum("ni,ni->n", h, Ph) + r
                K = Ph / s[:, None]
                err = y[:, f, ax] - rest[:, f, ax] - np.einsum("ni,ni->n", h, self.theta)
                loglik += np.where(judged, -0.5 * (err ** 2 / s + np.log(s)), 0.0)
                upd = active[:, None]
                self.theta = np.where(upd, self.theta + K * err[:, None], self.theta)
                P_new = self.P - np.einsum("ni,nj->nij", K, Ph)
                if ax == 2:  # forget once per loaded foot and tick
                    P_new = P_new / lam
                P_new = 0.5 * (P_new + np.transpose(P_new, (0, 2, 1)))
                self.P = np.where(upd[:, :, None], P_new, self.P)
                if ax == 2:
                    own = active[self._rows()]  # the residual logged: each robot's chosen form's
                    self.updates += own
                    self._res_sq += np.where(own, err[self._rows()] ** 2, 0.0)
                    self._res_n += own
            if J > 1:
                seen = judged[:n]
                self.logw[:, seen] = lam * self.logw[:, seen] + loglik.reshape(J, n)[:, seen]
        # the estimate stays within the bounds the model uses (no wind-up outside them)
        self.theta = np.clip(self.theta, cfg.scale_min, cfg.scale_max)

    def _log(self) -> None:
        rms = np.sqrt(self._res_sq / np.maximum(self._res_n, 1))
        rec = {"t_s": round(self.ticks * self.dt, 6), "scales": self.scales().round(5).tolist(),
               "contact_s": (self.contact_ticks * self.dt).round(4).tolist(),
               "updates": self.updates.tolist(),
               "load_residual_rms_n": np.where(self._res_n > 0, rms, np.nan).round(3).tolist()}
        if self.J > 1:
            rec["form"] = self.chosen.tolist()
            rec["form_weight"] = self.posterior()[self.chosen, np.arange(self.n)].round(4).tolist()
        self.log.append(rec)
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
        soil = SurrogateSoil(self.view.worlds * copies, self.view.bodies, replace(self.scfg, kernel="warp"), self.dt)
        self._models = models
        self._trial_groups = np.array([(c % models) * self.n + i for c in range(copies) for i in range(self.n)])
        soil.set_world_materials(self._trial_groups, self.materials(self.multipliers(models)))
        return soil

    def fill(self, trial: SurrogateSoil) -> None:
        """Every trial world takes its robot's model state (heightfield etc.) and current scales (and form)."""
        trial.set_world_materials(self._trial_groups, self.materials(self.multipliers(self._models)))
        trial.load_from(self.view)

    def pending_wrench(self) -> np.ndarray:
        """(N soil envs, B, 6): the model's soil wrench of the last tick (the trials' first queued wrench)."""
        return self.view.wrench

    def summary(self) -> dict:
        cfg = self.cfg
        how = {"rls": "identified on line (RLS)", "bank": f"a bank of {self.J} forms, each with its RLS scales; the "
               "trials on the most probable", "off": "fixed at the prior"}[cfg.identify]
        out = {"model_soil": f"surrogate, prior {cfg.prior}, per-robot scales ({how})",
               "model_prior": self.prior_info, "model_sha256_t0": self.hash, "model_sha256_end": self.model_hash(),
               "model_soil_ticks": self.ticks,
               "model_soil_max_sinkage_m": float((self.view.surface0 - self.view.height).max()) if self.n else 0.0,
               "scale_names": list(SCALES), "scales_end": self.scales().round(5).tolist(),
               "contact_s": (self.contact_ticks * self.dt).round(4).tolist(),
               "identification_log": self.log}
        if self.J > 1:
            out["bank"] = {"forms": [name for name, _ in self.forms], "form_end": self.chosen.tolist(),
                           "posterior_end": self.posterior().T.round(4).tolist()}
        return out
