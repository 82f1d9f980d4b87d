"""Teacher-guided sampling on the simulator: the planner as an evaluation policy (PRIVILEGED).

Every ``interval`` control steps, for all N real environments at once: clone their exact state into
the K*N trial environments (planner/trials.py), roll K candidate leg corrections forward over H
control steps with the frozen teacher evaluated on each trial's own (noise-free) observations,
score each trial (the pelvis XY path, planar velocity and height kernels of section 7, a failure
penalty for the section 8 criteria, optionally a cost of the correction's size) and keep the best
candidate (`argmax`, predictive sampling) or the exp(score / temperature) weighted mean (`mppi`). The
kept plan is applied until the next planning step and shifted by ``interval`` to seed the next one
(warm start).

Corrections go through the residual's channel and bound (policy/residual.py): action = teacher
mean + bound * tanh(u) on the twelve leg joints (bound 0.25 + 0.75 = 1.0 there), zero elsewhere;
u is piecewise linear over ``knots`` knots of the horizon (one knot: a constant offset). Candidate
0 is always the zero correction, candidate 1 the warm-started plan, the rest that plan plus
Gaussian noise of ``noise_scale``, drawn from a stream seeded by (seed, planning step): the same
numbers whatever ran before (``noise common``: the same draws at every planning step). With
``warm_start none`` candidates 1..K-1 are the zero correction plus noise: no plan carries over. The first
trial step applies the teacher's action on the real (possibly corrupted) observation, which the
real environment receives; the later ones see no noise.

The policy is privileged: it reads the evaluation loop's simulator state (``bind``), not only its
PolicyInput. Its numbers bound what a deployable residual could reach; they are not one.
"""

from __future__ import annotations

import copy
import time
from dataclasses import asdict

import numpy as np

from softtrack.planner.config import PlannerConfig
from softtrack.planner.trials import TrialWorld
from softtrack.policy.residual import BASE_BOUND, EXTRA_BOUND
from softtrack.robot import G1Spec

CENTER_CLIP = 0.995  # |tanh(u)| of a given centre at most this (the bound itself has no finite u)
PLAN_STREAM = 0x706C616E  # "plan": the candidates' random stream, apart from every other stream of the seed


def knot_weights(times: np.ndarray, horizon: int, knots: int) -> np.ndarray:
    """Piecewise-linear interpolation weights (len(times), knots) of knots spread evenly over
    [0, horizon - 1]; times past the last knot hold it."""
    t = np.minimum(np.asarray(times, float), horizon - 1)
    if knots == 1:
        return np.ones((len(t), 1))
    pos = t / (horizon - 1) * (knots - 1)
    lo = np.minimum(np.floor(pos).astype(int), knots - 2)
    frac = pos - lo
    w = np.zeros((len(t), knots))
    w[np.arange(len(t)), lo] = 1 - frac
    w[np.arange(len(t)), lo + 1] = frac
    return w


def mppi_weights(score: np.ndarray, temperature: float) -> np.ndarray:
    """MPPI's weights (K, N) of K candidates' scores (K, N): exp(score / temperature), normalized over the
    candidates (the best score subtracted first, which changes nothing but the overflow)."""
    w = np.exp((score - score.max(axis=0)) / temperature)
    return w / w.sum(axis=0)


class PlannerPolicy:
    """The planner as an evaluation policy: ``bind(runner)`` (the loop it plans for), then the loop's
    ``start``, ``reset`` and calls like any policy. ``parts`` records (teacher mean, correction) per
    step for the action accounting; ``summary()`` its planning statistics."""

    privileged = True
    pool = "mean"  # how the scores of one candidate's model variants make one (the MPC's robust scoring)

    def __init__(self, teacher, cfg: PlannerConfig = PlannerConfig(), seed: int = 0):
        cfg.check()
        self.teacher, self.cfg, self.seed = teacher, cfg, int(seed)
        self.legs = np.flatnonzero(G1Spec().leg_mask > 0)
        self.bound = BASE_BOUND + EXTRA_BOUND  # the residual's total bound on a leg action
        H = cfg.horizon
        self.w_time = knot_weights(np.arange(H), H, cfg.knots)  # (H, knots)
        knot_t = np.linspace(0, H - 1, cfg.knots) if cfg.knots > 1 else np.zeros(1)
        self.w_shift = knot_weights(knot_t + cfg.interval, H, cfg.knots)  # (knots, knots): plan shifted by interval
        self.world: TrialWorld | None = None
        self.keys: list[tuple[int, ...]] | None = None  # the environments' stream keys (EnvTask.stream_key)
        self._center: np.ndarray | None = None  # a correction the next planning step perturbs (center_on)
        self.parts: list[tuple[np.ndarray, np.ndarray]] = []
        self.plans = 0
        self.plan_s = 0.0
        self.trial_env_steps = 0
        self.kept = np.zeros(0, np.int64)  # per candidate: how often it was the argmax
        self.predicted_failures = 0  # planning steps (per environment) whose kept candidate failed in its trial
        self.nominal_failures = 0  # ... whose zero candidate failed in its trial
        # None, or a list that every planning step appends (candidates (K, N, knots * 12) before tanh, scores (K, N),
        # trial failed (K, N)) to: the data of an action-value fit (experiments/action_value_probe.py)
        self.trials: list | None = None

    def info(self) -> dict:
        return {"policy": "planner", "privileged": True, "planner": asdict(self.cfg), "planner_seed": self.seed,
                **self.teacher.info()}

    def bind(self, runner) -> None:
        """The evaluation loop whose environments this planner plans for (its host, soil and episode state)."""
        self.world = TrialWorld(runner, self.cfg.samples, self.cfg)
        self.keys = getattr(runner, "keys", None)

    def start(self, n: int) -> None:
        self.n = n
        self.plan = np.zeros((n, self.cfg.knots, len(self.legs)))  # the plan being applied (pre-tanh)
        self.since = self.cfg.interval  # plan at the first step
        self.kept = np.zeros(self.cfg.samples, np.int64)

    def reset(self, env: int) -> None:
        self.plan[env] = 0.0  # a new episode starts from the teacher alone

    # the state a later planning step depends on (its candidates' noise is drawn from (seed, plans)), and its counts
    SNAPSHOT = ("plan", "since", "kept", "plans", "plan_s", "trial_env_steps", "predicted_failures",
                "nominal_failures", "_center")

    def snapshot(self) -> dict:
        if self.trials is not None:
            raise NotImplementedError("a planner recording its trials (an action-value probe) cannot snapshot them")
        return {"parts": list(self.parts), **{k: copy.deepcopy(getattr(self, k)) for k in self.SNAPSHOT}}

    def restore(self, snap: dict) -> None:
        self.parts[:] = snap["parts"]
        for k in self.SNAPSHOT:
            setattr(self, k, copy.deepcopy(snap[k]))

    def correction(self, plan: np.ndarray, t: int) -> np.ndarray:
        """(..., 29) corrections of plans (..., knots, 12) at step t of their horizon."""
        u = np.einsum("k,...kj->...j", self.w_time[min(t, self.cfg.horizon - 1)], plan)
        out = np.zeros((*u.shape[:-1], 29), np.float32)  # float32, as the residual's correction and the teacher's mean
        out[..., self.legs] = self.bound * np.tanh(u)
        return out

    def __call__(self, inp, mean: np.ndarray | None = None) -> np.ndarray:
        """``mean``: the teacher's mean for ``inp.teacher_input`` when the caller already has it (distillation)."""
        mean = self.teacher.act(inp.teacher_input) if mean is None else mean
        if self.since >= self.cfg.interval:
            if self.world is None:
                raise RuntimeError("PlannerPolicy needs bind(runner) before it is called")
            self._plan(mean)
            self.since = 0
        corr = self.correction(self.plan, self.since)
        self.since += 1
        self.parts.append((mean.copy(), corr))
        return mean + corr

    def center_on(self, correction: np.ndarray) -> None:
        """Let the next planning step's candidates perturb this correction ((N, 29); the legs are read) in place
        of the shifted plan: a local improvement of another policy's action (distillation's student-centred
        labels). Used once; a later call replaces it."""
        u = np.arctanh(np.clip(np.asarray(correction, np.float64)[:, self.legs] / self.bound, -CENTER_CLIP, CENTER_CLIP))
        self._center = np.repeat(u[:, None, :], self.cfg.knots, axis=1)

    def candidates(self) -> np.ndarray:
        """(K, N, knots, 12): zero, the shifted plan, the shifted plan plus noise (warm start `none`: zero,
        then zero plus noise; after ``center_on``: zero, the given correction, it plus noise)."""
        cfg, K = self.cfg, self.cfg.samples
        cand = np.zeros((K, self.n, cfg.knots, len(self.legs)))
        first = 1 if cfg.warm_start == "none" and self._center is None else 2  # the first noisy candidate
        if self._center is not None:
            cand[1:] = self._center
        elif cfg.warm_start == "shift":
            cand[1:] = np.einsum("ij,njl->nil", self.w_shift, self.plan)
        if K > first:
            step = self.plans if cfg.noise == "per-step" else 0
            if self.keys is None:  # no keyed environments (a loop without tasks): one stream for all
                rng = np.random.default_rng([self.seed, PLAN_STREAM, step])
                cand[first:] += cfg.noise_scale * rng.standard_normal((K - first, *cand.shape[1:]))
            else:  # each environment's own stream: the same candidates whatever else runs beside it
                for e, key in enumerate(self.keys):
                    rng = np.random.default_rng([self.seed, PLAN_STREAM, *key, step])
                    cand[first:, e] += cfg.noise_scale * rng.standard_normal((K - first, *cand.shape[2:]))
        return cand

    def _plan(self, mean: np.ndarray) -> None:
        t0 = time.perf_counter()
        cfg, K, N, w = self.cfg, self.cfg.samples, self.n, self.world
        cand = self.candidates()
        self._center = None
        self._load_trials()
        M = w.k // K  # model variants per candidate (the MPC's robust scoring; 1 for the planner)
        flat = np.repeat(cand, M, axis=0).reshape(K * M * N, cfg.knots, len(self.legs))  # trial (k * M + m) * N + e
        score = np.zeros(K * M * N)
        first = np.tile(mean, (K * M, 1))  # the real environment's teacher action, on its real observation
        for t in range(cfg.horizon):
            base = first if t == 0 else self.teacher.act(w.teacher_input())
            corr = self.correction(flat, t)
            score += w.step(base + corr)
            if cfg.effort_weight > 0:
                score -= cfg.effort_weight * np.mean(np.square(corr[:, self.legs], dtype=np.float64), axis=1)
        score = score.reshape(K, M, N)
        score = score.min(axis=1) if self.pool == "worst" else score.mean(axis=1)
        failed = w.failed.reshape(K, M, N).any(axis=1)
        if self.trials is not None:
            self.trials.append((cand.reshape(K, N, -1).astype(np.float32), score.astype(np.float32), failed.copy()))
        if cfg.mode == "argmax":
            best = np.argmax(score, axis=0)  # the first of equal scores: the zero correction wins a tie
            self.plan = cand[best, np.arange(N)]
            np.add.at(self.kept, best, 1)
            self.predicted_failures += int(failed[best, np.arange(N)].sum())
        else:
            self.plan = np.einsum("kn,knij->nij", mppi_weights(score, cfg.temperature), cand)
            np.add.at(self.kept, np.argmax(score, axis=0), 1)
            self.predicted_failures += int(failed[np.argmax(score, axis=0), np.arange(N)].sum())
        self.nominal_failures += int(failed[0].sum())
        self.plans += 1
        self.trial_env_steps += K * M * N * cfg.horizon
        self.plan_s += time.perf_counter() - t0

    def _load_trials(self) -> None:
        """The trials take the real environments' exact state (the MPC starts them from its estimate instead)."""
        self.world.load()

    def summary(self) -> dict:
        """Planning statistics of the run (wall time is this machine's, the trials' share of it)."""
        warm = self.cfg.warm_start == "shift"
        return {"privileged": True, "planning_steps": self.plans, "planning_wall_s": self.plan_s,
                "planning_s_per_step": self.plan_s / max(self.plans, 1), "trial_env_steps": self.trial_env_steps,
                "kept_candidate_counts": {"zero": int(self.kept[0]) if len(self.kept) else 0,
                                          "warm_start": int(self.kept[1]) if len(self.kept) > 1 and warm else 0,
                                          "sampled": int(self.kept[2 if warm else 1:].sum())},
                "trials_zero_candidate_failed": self.nominal_failures,
                "trials_kept_candidate_failed": self.predicted_failures,
                "note": "privileged: the planner uses the simulator (robot, soil state, reference) as its model",
                **(self.world.model.summary() if self.world is not None and self.world.model is not None else {})}
