"""Tracking errors by episode age (eval/metrics.py AGE_EDGES_S, age_matched_rmse; eval/rollout.py episode_ages): the
diagnostic beside gate 3, whose RMSE pools steps of every age."""

from __future__ import annotations

import numpy as np
import pytest

from softtrack.eval import metrics as M
from softtrack.eval.rollout import episode_ages


def test_episode_ages_restart_at_every_new_episode():
    ep = np.array([[0, 0], [0, 0], [1, 0], [1, 0], [1, 1], [2, 1]])
    np.testing.assert_array_equal(episode_ages(ep), [[1, 1], [2, 2], [1, 3], [2, 4], [3, 1], [1, 2]])
    # a step of age a falls in the bin (lo, hi]: 0.25 s is the first bin's last age, 8 s the (4, 8] bin's
    np.testing.assert_array_equal(M.age_bins(np.array([0.02, 0.25, 0.26, 0.5, 0.51, 8.0, 9.0])), [0, 0, 1, 1, 2, 5, 6])


def _summary(steps_by_bin: dict[int, tuple[int, float]]) -> dict:
    """A summary with ``n`` steps of root error ``e`` (and planar velocity error 2 e) in each given age bin."""
    s = M.TrackingStats(control_dt=0.02)
    for b, (n, e) in steps_by_bin.items():
        for _ in range(n):
            s.add_step(e ** 2, (2 * e) ** 2, e)
        s.steps_by_age[b] += n
        s.sq_root_by_age[b] += n * e ** 2
        s.sq_planar_vel_by_age[b] += n * (2 * e) ** 2
    return s.summary()


def test_age_matched_rmse_weighs_the_candidate_by_the_baselines_ages():
    """A baseline that lives 0.5 s with small errors; a candidate as good at those ages that lives on into larger
    ones: pooled over all its steps it tracks worse (gate 3's view), at the baseline's ages it does not."""
    base = _summary({0: (100, 0.02), 1: (50, 0.10)})
    cand = _summary({0: (300, 0.02), 1: (50, 0.10), 3: (300, 0.50)})  # more young steps: it restarts more often
    assert cand["root_rmse_m"] > 3 * base["root_rmse_m"]
    am = M.age_matched_rmse(base, cand)
    assert am["root_rmse_m"] == pytest.approx(base["root_rmse_m"])
    assert am["baseline_root_rmse_m"] == pytest.approx(base["root_rmse_m"])
    assert am["planar_velocity_rmse_mps"] == pytest.approx(2 * base["root_rmse_m"])
    assert am["baseline_steps_covered"] == 1.0
    # weighted by its own steps in those bins it would not be (300 young steps to the baseline's 100)
    assert abs(am["root_rmse_m"] - np.sqrt((300 * 0.02 ** 2 + 50 * 0.1 ** 2) / 350)) > 0.01
    worse = _summary({0: (100, 0.04), 1: (50, 0.10)})
    assert M.age_matched_rmse(base, worse)["root_rmse_m"] > base["root_rmse_m"]
    # a bin the candidate never reached is left out and said so
    short = _summary({0: (100, 0.02)})
    am = M.age_matched_rmse(base, short)
    assert am["baseline_steps_covered"] == pytest.approx(100 / 150) and am["root_rmse_m"] == pytest.approx(0.02)
    # pooled families add their bins
    pooled = M.pool([M.TrackingStats(control_dt=0.02, steps_by_age=[1] + [0] * 6),
                     M.TrackingStats(control_dt=0.02, steps_by_age=[2, 3] + [0] * 5)]).summary()
    assert pooled["by_episode_age"]["steps"] == [3, 3, 0, 0, 0, 0, 0]


def test_a_family_is_standardized_over_its_clips_and_ages():
    """Two clips, one easy and one hard: the candidate spends its young steps on the easy one. Pooled over the family
    within each age bin it would look better than the baseline; over (clip, age bin) strata it is the same."""
    def family(clips):
        out = {"clips": {k: _summary(v) for k, v in clips.items()}}
        s = M.TrackingStats(control_dt=0.02)
        for k, v in clips.items():
            for b, (n, e) in v.items():
                s.steps_by_age[b] += n
                s.sq_root_by_age[b] += n * e ** 2
                s.sq_planar_vel_by_age[b] += n * (2 * e) ** 2
        out["by_episode_age"] = s.summary()["by_episode_age"]
        return out

    base = family({"easy": {0: (100, 0.02)}, "hard": {0: (100, 0.20)}})
    cand = family({"easy": {0: (300, 0.02)}, "hard": {0: (10, 0.20)}})
    am = M.age_matched_rmse(base, cand)
    assert am["strata"] == "clip x age bin"
    assert am["root_rmse_m"] == pytest.approx(am["baseline_root_rmse_m"])
    pooled = M.age_matched_rmse({"by_episode_age": base["by_episode_age"]}, {"by_episode_age": cand["by_episode_age"]})
    assert pooled["strata"] == "age bin" and pooled["root_rmse_m"] < 0.5 * am["root_rmse_m"]
    assert M.age_matched_rmse(base, family({"easy": {1: (5, 0.1)}, "hard": {1: (5, 0.1)}}))["root_rmse_m"] is None


def test_a_real_evaluation_bins_every_step_by_its_episodes_age():
    """The teacher on the near-frictionless sand of cpu_voxel0.04 falls about every half second: every logged step
    is in one bin, the bins' sums are the totals, and no step is older than the longest episode."""
    from softtrack.env.reference import EnvTask
    from softtrack.eval.policies import TeacherPolicy
    from softtrack.eval.rollout import TrackingRunner
    from softtrack.motion.library import window_set
    from softtrack.policy.teachers import load_teacher
    from softtrack.soil.config import SoilConfig
    from softtrack.soil.setup import build_world
    from softtrack.soil.surrogate import SurrogateConfig
    from softtrack.terrain.map import build_map
    from softtrack.terrain.placement import PlacementConfig, Placer

    teacher = load_teacher(None)
    placer = Placer(build_map(0), PlacementConfig(), seed=23)
    soil = SoilConfig(backend="surrogate", surrogate=SurrogateConfig(preset="cpu_voxel0.04"))
    host, coupling = build_world(soil, ["sand"], placer, drive=teacher.drive)
    r = TrackingRunner([EnvTask("sand", window_set("dev")[0])], TeacherPolicy(teacher), seed=23, host=host,
                       placer=placer, coupling=coupling)
    r.run(1.6)
    s = r.stats[0].summary()
    a = s["by_episode_age"]
    assert s["task_failures"] >= 2  # episodes restarted, so young steps come back after old ones
    assert sum(a["steps"]) == s["control_steps"]
    assert sum(a["sq_root_sum"]) == pytest.approx(s["root_rmse_m"] ** 2 * s["control_steps"], rel=1e-12)
    assert sum(a["sq_planar_vel_sum"]) == pytest.approx(s["planar_velocity_rmse_mps"] ** 2 * s["control_steps"],
                                                        rel=1e-12)
    oldest = max([*s["failure_ages_s"], 0.0])
    ages = episode_ages(r.step_errors()["episode"])[:, 0] * r.host.control_dt
    assert ages.max() <= max(oldest, 1.6) + 1e-9 and ages.min() == pytest.approx(r.host.control_dt)
    assert a["steps"][0] > 12  # the first quarter second of every episode, more than once
    assert a["steps"][0] == int((ages <= 0.25 + 1e-9).sum())
