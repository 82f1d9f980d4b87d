"""Model-predictive control: the planner's sampling and scoring on a model that knows only what a robot could know.

``softtrack evaluate --policy mpc`` (docs/mpc.md). The sampling, candidates, horizon, score and warm start are
the planner's (planner/sampling.py, ``--planner.*``); what changes is the model the trials run on:

- **the soil**: the MPC's own model soil (planner/model.py), built from ``--mpc.*`` alone and identified on line
  from the feet's noisy measured loads, never the world's soil, parameters or state;
- **the start state**: the MPC's state estimate (planner/estimate.py): joint and gyro readings with section 6's
  corruption, a tilt from the corrupted gravity, a drifting heading and base position, a noisy base velocity;
  a fresh solver state (no warm start of the world's contacts) and the model's own soil wrench queued;
- **robust scoring** (optional): each candidate scored over M model soils, their mean or their worst.

What the MPC reads of the evaluation loop besides its PolicyInput, and why a robot has it: the reference and the
episode's age (its task and clock), its own previous action and PD targets (its own command), the terrain's
layout (tile geometry: a map), and, only through its sensor models, the world's state (the estimate) and the
soil wrench on its feet (the load measurement). It never reads the world's soil parameters, soil state, random
streams or solver state. The trials themselves are noise-free, as the planner's.
"""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from softtrack.planner.config import MPCConfig, PlannerConfig
from softtrack.planner.estimate import StateEstimate
from softtrack.planner.model import SoilModel
from softtrack.planner.sampling import PlannerPolicy
from softtrack.planner.trials import TrialWorld


class MPCPolicy(PlannerPolicy):
    """The MPC as an evaluation policy (``bind``, ``start``, ``reset``, calls; ``summary()``)."""

    privileged = False

    def __init__(self, teacher, cfg: PlannerConfig = PlannerConfig(), mpc: MPCConfig = MPCConfig(), seed: int = 0):
        mpc.check()
        super().__init__(teacher, cfg, seed)
        self.mpc = mpc
        self.pool = mpc.robust_score
        self.soil_model: SoilModel | None = None
        self.estimate: StateEstimate | None = None
        self.estimate_error_sum = None

    def info(self) -> dict:
        return {"policy": "mpc", "privileged": False, "planner": asdict(self.cfg), "mpc": asdict(self.mpc),
                "planner_seed": self.seed, **self.teacher.info()}

    def bind(self, runner) -> None:
        self.runner = runner
        M = self.mpc.robust_models
        coupling = runner.coupling
        keys = getattr(runner, "keys", None)
        self.soil_model = (SoilModel(coupling, self.mpc, runner.host.dt, self.seed,
                                     None if keys is None else [keys[e] for e in coupling.soil_envs])
                           if coupling is not None else None)
        self.world = TrialWorld(runner, self.cfg.samples * M, self.cfg, soil_model=self.soil_model, models=M)
        self.estimate = StateEstimate(runner, self.mpc.estimate, self.mpc.velocity_noise, self.seed, self.mpc.exact_parts,
                                       self.mpc.tilt_gain)
        self.keys = getattr(runner, "keys", None)

    def start(self, n: int) -> None:
        super().start(n)
        self.estimate_error_sum = np.zeros((n, 3))
        self.estimate_error_max = np.zeros((n, 3))
        self.estimate_steps = 0

    def snapshot(self) -> dict:
        """The planner's state, the estimate's (its streams, drift, counter), the model soil's (its heightfield,
        identification and sensor streams) and the logged estimate errors: an exact resume."""
        return {**super().snapshot(), "estimate": self.estimate.snapshot(),
                "soil_model": None if self.soil_model is None else self.soil_model.snapshot(),
                "estimate_errors": (self.estimate_error_sum.copy(), self.estimate_error_max.copy(), self.estimate_steps)}

    def restore(self, snap: dict) -> None:
        super().restore(snap)
        self.estimate.restore(snap["estimate"])
        if self.soil_model is not None:
            self.soil_model.restore(snap["soil_model"])
        s, m, self.estimate_steps = snap["estimate_errors"]
        if s.shape[1] == 2:  # a resume point of before the tilt error was logged: its sum starts at the resume
            s, m = (np.concatenate([a, np.zeros((len(a), 1))], axis=1) for a in (s, m))
        self.estimate_error_sum, self.estimate_error_max = s.copy(), m.copy()

    def reset(self, env: int) -> None:
        super().reset(env)
        if self.estimate is not None:
            self.estimate.reset(env)

    def __call__(self, inp, mean: np.ndarray | None = None) -> np.ndarray:
        core = self.runner.core
        est = self.estimate
        est.update(inp, inp.ref_anchor_pos, core.ep_steps * self.runner.host.control_dt)
        err = est.errors(inp)  # logged only
        e2 = np.stack([err["position_m"], err["velocity_mps"], err["tilt_rad"]], axis=1)
        self.estimate_error_sum += e2
        self.estimate_error_max = np.maximum(self.estimate_error_max, e2)
        self.estimate_steps += 1
        return super().__call__(inp, mean)

    def _load_trials(self) -> None:
        est = self.estimate
        self.world.load((est.qpos, est.qvel, est.term.over_s))

    def summary(self) -> dict:
        out = super().summary()
        out.pop("note", None)
        out["privileged"] = False
        out["note"] = ("not privileged: the trials start from the MPC's state estimate and run on its own soil model "
                       "(docs/mpc.md); the world's soil parameters, soil state and solver state are never read")
        steps = max(self.estimate_steps, 1)
        out["estimate"] = {"mode": self.mpc.estimate,
                           "mean_position_error_m": (self.estimate_error_sum[:, 0] / steps).round(5).tolist(),
                           "max_position_error_m": self.estimate_error_max[:, 0].round(5).tolist(),
                           "mean_velocity_error_mps": (self.estimate_error_sum[:, 1] / steps).round(5).tolist(),
                           "mean_tilt_error_rad": (self.estimate_error_sum[:, 2] / steps).round(5).tolist(),
                           "max_tilt_error_rad": self.estimate_error_max[:, 2].round(5).tolist()}
        if self.soil_model is not None:
            out.update(self.soil_model.summary())
            out["soil_envs"] = list(self.runner.coupling.soil_envs)
        else:
            out["model_soil"] = "none (no environment on soil)"
        return out
