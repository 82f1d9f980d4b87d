"""Tracking metrics, report section 11.

Root RMSE is the square root of the mean squared 3D pelvis/reference position error,
failing trajectories included; planar-velocity RMSE uses the squared XY velocity-vector
error. Clips are pooled through their squared errors, never by averaging RMSE values.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from softtrack.env.terminations import FAILURE_CRITERIA, EpisodeEnd


def rmse(sq_sum: float, n: int) -> float:
    return float(np.sqrt(sq_sum / n)) if n > 0 else float("nan")


FULL_REFERENCE_CONTACT_S = 1.0  # section 10.3 gate 5: a full reference with >= 1 s material contact
AGE_EDGES_S = (0.0, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
"""Lower edges (s) of the episode-age bins of the age-stratified errors (the last bin is open): a step of age a
(seconds since its episode began, at the step's end) falls in the bin whose edges hold a in (lo, hi]. Not a
report number: a diagnostic beside gate 3, whose RMSE pools steps of every age (``age_matched_rmse``)."""


def age_bins(age_s: np.ndarray) -> np.ndarray:
    """Bin index (AGE_EDGES_S) of each episode age (s)."""
    return np.searchsorted(np.asarray(AGE_EDGES_S), np.asarray(age_s) - 1e-9, side="right") - 1


def _zeros() -> list:
    return [0.0] * len(AGE_EDGES_S)


@dataclass
class TrackingStats:
    """Sums over evaluated control steps of one clip (or a pool of clips)."""
    control_dt: float
    steps: int = 0
    sq_root_err: float = 0.0
    sq_planar_vel_err: float = 0.0
    local_body_err: float = 0.0
    episodes: int = 0
    task_failures: int = 0
    failures_by_criterion: dict = field(default_factory=lambda: {c: 0 for c in FAILURE_CRITERIA})
    reference_ends: int = 0
    time_limits: int = 0
    full_references: int = 0
    failure_ages_s: list = field(default_factory=list)
    soil_contact_s: float = 0.0
    full_references_with_contact: int = 0  # full references with >= 1 s material contact (gate 5)
    failure_tilts_rad: list = field(default_factory=list)  # pelvis tilt from world vertical at failure
    steps_by_age: list = field(default_factory=_zeros)  # control steps per episode-age bin (AGE_EDGES_S)
    sq_root_by_age: list = field(default_factory=_zeros)  # squared root error summed per bin
    sq_planar_vel_by_age: list = field(default_factory=_zeros)  # squared planar velocity error summed per bin

    def add_step(self, sq_root: float, sq_vel: float, local_err: float) -> None:
        self.steps += 1
        self.sq_root_err += float(sq_root)
        self.sq_planar_vel_err += float(sq_vel)
        self.local_body_err += float(local_err)

    def add_end(self, end: EpisodeEnd, i: int, started_at_zero: bool, age_s: float, contact_s: float = 0.0,
                tilt_rad: float = float("nan")) -> None:
        if not end.done[i]:
            return
        self.episodes += 1
        if end.failed[i]:
            self.task_failures += 1
            self.failure_ages_s.append(age_s)
            self.failure_tilts_rad.append(tilt_rad)
            for c, v in end.criteria.items():
                self.failures_by_criterion[c] = self.failures_by_criterion.get(c, 0) + int(v[i])
        elif end.reference_end[i]:
            self.reference_ends += 1
            self.full_references += int(started_at_zero)
            self.full_references_with_contact += int(started_at_zero and contact_s >= FULL_REFERENCE_CONTACT_S - 1e-9)
        else:
            self.time_limits += 1

    def merged(self, other: "TrackingStats") -> "TrackingStats":
        crit = {c: self.failures_by_criterion.get(c, 0) + other.failures_by_criterion.get(c, 0)
                for c in set(self.failures_by_criterion) | set(other.failures_by_criterion)}
        return TrackingStats(
            control_dt=self.control_dt, steps=self.steps + other.steps,
            sq_root_err=self.sq_root_err + other.sq_root_err,
            sq_planar_vel_err=self.sq_planar_vel_err + other.sq_planar_vel_err,
            local_body_err=self.local_body_err + other.local_body_err,
            episodes=self.episodes + other.episodes, task_failures=self.task_failures + other.task_failures,
            failures_by_criterion=crit, reference_ends=self.reference_ends + other.reference_ends,
            time_limits=self.time_limits + other.time_limits,
            full_references=self.full_references + other.full_references,
            failure_ages_s=self.failure_ages_s + other.failure_ages_s,
            soil_contact_s=self.soil_contact_s + other.soil_contact_s,
            full_references_with_contact=self.full_references_with_contact + other.full_references_with_contact,
            failure_tilts_rad=self.failure_tilts_rad + other.failure_tilts_rad,
            **{k: [a + b for a, b in zip(getattr(self, k), getattr(other, k), strict=True)]
               for k in ("steps_by_age", "sq_root_by_age", "sq_planar_vel_by_age")})

    def summary(self) -> dict:
        return {
            "task_failures": self.task_failures,
            "failures_by_criterion": dict(sorted(self.failures_by_criterion.items())),
            "root_rmse_m": rmse(self.sq_root_err, self.steps),
            "planar_velocity_rmse_mps": rmse(self.sq_planar_vel_err, self.steps),
            "mean_local_body_error_m": self.local_body_err / self.steps if self.steps else float("nan"),
            "full_references": self.full_references,
            "reference_ends": self.reference_ends,
            "time_limits": self.time_limits,
            "episodes_ended": self.episodes,
            "robot_seconds": round(self.steps * self.control_dt, 9),
            "control_steps": self.steps,
            "failure_ages_s": [round(a, 4) for a in self.failure_ages_s],
            "soil_contact_s": round(self.soil_contact_s, 9),
            "full_references_with_contact": self.full_references_with_contact,
            "failure_tilts_rad": [round(a, 4) for a in self.failure_tilts_rad],
            "by_episode_age": {"edges_s": list(AGE_EDGES_S), "steps": [int(n) for n in self.steps_by_age],
                               "sq_root_sum": [float(v) for v in self.sq_root_by_age],
                               "sq_planar_vel_sum": [float(v) for v in self.sq_planar_vel_by_age],
                               "root_rmse_m": [rmse(v, int(n)) if n else None
                                               for v, n in zip(self.sq_root_by_age, self.steps_by_age)],
                               "planar_velocity_rmse_mps": [rmse(v, int(n)) if n else None for v, n in
                                                            zip(self.sq_planar_vel_by_age, self.steps_by_age)]},
        }


def age_matched_rmse(baseline: dict, candidate: dict) -> dict:
    """The candidate's root and planar-velocity RMSE with its steps weighted to the baseline's episode ages
    (direct standardization over the AGE_EDGES_S bins: each bin's mean squared error of the candidate, weighted by
    the baseline's steps in that bin). Gate 3 pools steps of every age, so a policy whose episodes live longer is
    judged on older, larger errors than one that falls early; this compares the two at the same ages. ``baseline``
    and ``candidate``: family or clip summaries (``TrackingStats.summary()``). Bins where the candidate has no step
    are left out; ``baseline_steps_covered`` says what share of the baseline's steps the rest weigh. Family summaries
    with the same clips are standardized over (clip, age bin) strata; None where nothing is left to weigh."""
    cb, cc = baseline.get("clips"), candidate.get("clips")
    parts = ([(cb[k]["by_episode_age"], cc[k]["by_episode_age"]) for k in sorted(cb)]
             if cb and cc and set(cb) == set(cc) else [(baseline["by_episode_age"], candidate["by_episode_age"])])
    if any(b["edges_s"] != c["edges_s"] for b, c in parts):
        raise ValueError("the two summaries bin episode ages differently")
    # a family with clips: strata are (clip, age bin), so the candidate's clip mix within a bin is the baseline's
    nb = np.concatenate([np.array(b["steps"], float) for b, _ in parts])
    nc = np.concatenate([np.array(c["steps"], float) for _, c in parts])
    ok = (nb > 0) & (nc > 0)
    w = np.where(ok, nb, 0.0)
    out = {"baseline_steps_covered": float(w.sum() / nb.sum()) if nb.sum() > 0 else None,
           "strata": "clip x age bin" if len(parts) > 1 else "age bin"}
    for key, name in (("sq_root_sum", "root_rmse_m"), ("sq_planar_vel_sum", "planar_velocity_rmse_mps")):
        sc = np.concatenate([np.array(c[key]) for _, c in parts])
        sb = np.concatenate([np.array(b[key]) for b, _ in parts])
        mse_c = np.divide(sc, nc, out=np.zeros(len(nc)), where=nc > 0)
        mse_b = np.divide(sb, nb, out=np.zeros(len(nb)), where=nb > 0)
        out[name] = float(np.sqrt((w * mse_c).sum() / w.sum())) if w.sum() > 0 else None
        out[f"baseline_{name}"] = float(np.sqrt((w * mse_b).sum() / w.sum())) if w.sum() > 0 else None
    return out


def pool(stats: list[TrackingStats]) -> TrackingStats:
    out = TrackingStats(control_dt=stats[0].control_dt)
    for s in stats:
        out = out.merged(s)
    return out
