"""The planner's objective checked against computations of our own, not against its recorded scores: a trial's
score from its post-step state and the reference by the report's section-7 kernels (widths 0.30 m, 0.45 m,
0.75 m/s), a trial placed to fall scored as the failure penalty, MPPI's weights by hand, the multi-knot
interpolation between its knots, and candidate 1 as the shifted plan (issue: tests that fail when the code is
wrong; each mutation named in a docstring was tried by hand and fails its test)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from conftest import small_runner
from softtrack.planner.config import PlannerConfig
from softtrack.planner.sampling import PlannerPolicy, knot_weights, mppi_weights
from softtrack.planner.trials import TrialWorld
from softtrack.policy.teachers import load_teacher

REPORT_WIDTHS = {"xy": 0.30, "z": 0.45, "v": 0.75}  # section 7: anchor xy, anchor z, pelvis planar velocity


@pytest.fixture(scope="module")
def teacher():
    return load_teacher(None)


def test_a_trial_scores_the_kernels_of_its_state_and_a_falling_one_the_penalty(teacher):
    """Trial 0 steps from the real state; trial 1 has its pelvis lifted 0.7 m (beyond the 0.6 m immediate
    failure). Trial 0's score equals 2 exp(-dxy²/0.30²) + 2 exp(-dz²/0.45²) + 1 exp(-dv²/0.75²) computed here
    from its state and the clip; trial 1's is -10. Mutations tried: the penalty's sign, a kernel's width or
    weight, the velocity kernel on 3 axes."""
    r = small_runner(teacher, "rigid", "ground")
    for _ in range(5):
        r.step()
    cfg = PlannerConfig()
    w = TrialWorld(r, 2, cfg)
    w.load()
    m, d = w.host.models[1], w.host.datas[1]
    d.qpos[2] += 0.7  # in the air: 2 mm of fall in one control step, 0.7 m off the reference
    mujoco.mj_forward(m, d)
    w.host.gather(w.host.buffers)
    score = w.step(teacher.act(w.observation()))
    assert score[1] == -cfg.failure_penalty and w.failed[1] and not w.failed[0]
    assert w.failed_at.tolist() == [-1, 1]  # trial 1 failed at its first step, trial 0 not at all
    clip = r.tasks[0].clip
    frame = int(r.core.frame[0]) + 1
    pel = clip.body_index("pelvis")
    ref_p = clip.body_pos_w[frame, pel] + r.core.ref_offset[0]
    ref_v = clip.body_lin_vel_w[frame, pel]
    p, v = w.host.datas[0].qpos[0:3], w.host.datas[0].qvel[0:3]
    dxy2 = (p[0] - ref_p[0]) ** 2 + (p[1] - ref_p[1]) ** 2
    want = (cfg.xy_weight * math.exp(-dxy2 / REPORT_WIDTHS["xy"] ** 2)
            + cfg.height_weight * math.exp(-(p[2] - ref_p[2]) ** 2 / REPORT_WIDTHS["z"] ** 2)
            + cfg.velocity_weight * math.exp(-((v[0] - ref_v[0]) ** 2 + (v[1] - ref_v[1]) ** 2) / REPORT_WIDTHS["v"] ** 2))
    assert score[0] == pytest.approx(want, rel=1e-12)
    assert 0 < score[0] < cfg.xy_weight + cfg.height_weight + cfg.velocity_weight


def test_mppi_weights_by_hand():
    """exp(score / T) normalized over the candidates; mutations tried: no temperature, the sign, normalizing
    over the environments."""
    score = np.array([[1.0, 0.0], [2.0, 0.0], [4.0, -1.0]])
    got = mppi_weights(score, 0.5)
    e = np.exp(np.array([1.0, 2.0, 4.0]) / 0.5)
    np.testing.assert_allclose(got[:, 0], e / e.sum(), rtol=1e-12)
    e = np.exp(np.array([0.0, 0.0, -1.0]) / 0.5)
    np.testing.assert_allclose(got[:, 1], e / e.sum(), rtol=1e-12)
    frac = np.array([[0.3], [1.1], [0.7]])  # scores that are not whole multiples of the temperature
    e = np.exp(frac[:, 0] / 0.5)
    np.testing.assert_allclose(mppi_weights(frac, 0.5)[:, 0], e / e.sum(), rtol=1e-12)


def test_knots_interpolate_linearly_between_their_times():
    """Three knots over a 9-step horizon sit at steps 0, 4 and 8; step 1 is a quarter of the way from the first
    to the second, step 6 half-way from the second to the third, step 11 holds the last. Mutation tried: frac²."""
    w = knot_weights(np.array([0, 1, 2, 4, 6, 8, 11]), 9, 3)
    np.testing.assert_allclose(w, [[1, 0, 0], [0.75, 0.25, 0], [0.5, 0.5, 0], [0, 1, 0], [0, 0.5, 0.5], [0, 0, 1],
                                   [0, 0, 1]], atol=1e-15)


def test_candidate_0_is_zero_and_candidate_1_the_plan_shifted_by_the_interval(teacher):
    """With knots at steps 0, 4, 8 and interval 2, the shifted plan's knots are the plan at steps 2, 6 and 10
    (held): (p0 + p1) / 2, (p1 + p2) / 2, p2. Mutation tried: an unshifted warm start."""
    p = PlannerPolicy(teacher, PlannerConfig(samples=4, horizon=9, knots=3, interval=2, noise_scale=0.3))
    p.start(2)
    rng = np.random.default_rng(0)
    p.plan = rng.standard_normal(p.plan.shape)
    cand = p.candidates()
    assert np.all(cand[0] == 0)
    p0, p1, p2 = p.plan[:, 0], p.plan[:, 1], p.plan[:, 2]
    np.testing.assert_allclose(cand[1], np.stack([(p0 + p1) / 2, (p1 + p2) / 2, p2], axis=1), atol=1e-12)
    assert not np.allclose(cand[2], cand[1])  # the rest: the shifted plan plus noise
    # ... noise of --planner.noise-scale per knot and leg action (mutation tried: the scale added, not multiplied)
    wide = PlannerPolicy(teacher, PlannerConfig(samples=256, horizon=9, knots=3, interval=2, noise_scale=0.3))
    wide.start(2)
    wide.plan = p.plan
    c = wide.candidates()
    assert abs((c[2:] - c[1]).std() - 0.3) < 0.02 and abs((c[2:] - c[1]).mean()) < 0.02
    assert wide.bound == 1.0  # a leg action's whole bound, the residual's 0.25 + 0.75 (policy/residual.py)


def test_four_knots_interpolate_on_their_last_segment():
    """Four knots over a 10-step horizon sit at steps 0, 3, 6, 9; step 7 is a third of the way from the third to
    the fourth (mutation tried: the last segment's index from knots % 2)."""
    w = knot_weights(np.array([7, 9]), 10, 4)
    np.testing.assert_allclose(w, [[0, 0, 2 / 3, 1 / 3], [0, 0, 0, 1]], atol=1e-12)


def test_the_orientation_kernel_and_a_second_step_by_the_reports_widths(teacher):
    """With --planner.orientation-weight 1 a trial's score adds exp(-angle^2 / 0.40^2) of its pelvis
    against the reference (section 7's tracking_anchor_ori width; the angle by scipy here); the second step is
    scored against the reference two frames on (mutations tried: the kernel divided in, its width cubed, the
    trial clock advanced by 2 or not at all)."""
    from scipy.spatial.transform import Rotation

    r = small_runner(teacher, "rigid", "ground")
    for _ in range(5):
        r.step()
    base, ori = PlannerConfig(), PlannerConfig(orientation_weight=1.0)
    scores = []
    for cfg in (base, ori):
        w = TrialWorld(r, 1, cfg)
        w.load()
        w.step(teacher.act(w.observation()))
        scores.append(w.step(teacher.act(w.observation()))[0])
        q = Rotation.from_quat(w.host.datas[0].qpos[3:7], scalar_first=True)
    clip = r.tasks[0].clip
    frame = int(r.core.frame[0]) + 2
    ref = Rotation.from_quat(clip.body_quat_w[frame, clip.body_index("pelvis")], scalar_first=True)
    angle = (ref.inv() * q).magnitude()
    assert scores[1] - scores[0] == pytest.approx(math.exp(-angle ** 2 / 0.40 ** 2), rel=1e-9)
    p = w.host.datas[0].qpos[0:3]
    ref_p = clip.body_pos_w[frame, clip.body_index("pelvis")] + r.core.ref_offset[0]
    assert (p[2] - ref_p[2]) ** 2 < 0.45 ** 2  # (the height kernel's own check is the one-step test)


def test_center_on_is_the_corrections_inverse_tanh_at_every_knot(teacher):
    """A student's leg correction c becomes the plan's centre arctanh(c / 1.0) at every knot, clipped to
    +-arctanh(0.995) (mutations tried: the bound added, the lower clip at zero, the knots repeated on the wrong
    axis); the other joints are not read."""
    p = PlannerPolicy(teacher, PlannerConfig(samples=4, horizon=9, knots=3))
    p.start(2)
    corr = np.zeros((2, 29))
    legs = p.legs
    corr[:, legs] = np.linspace(-0.999, 0.6, 24).reshape(2, 12)
    corr[:, 12:] = 5.0  # arms and waist: never read
    p.center_on(corr)
    want = np.arctanh(np.clip(corr[:, legs], -0.995, 0.995))
    assert p._center.shape == (2, 3, 12)
    for k in range(3):
        np.testing.assert_allclose(p._center[:, k], want, rtol=1e-12)


@pytest.mark.parametrize("mode", ["argmax", "mppi"])
def test_the_planners_plan_and_counts_follow_its_recorded_trials(teacher, mode):
    """Three planning steps on mud, every candidate's score and failure recorded: the plan kept is the argmax
    candidate (argmax) or the MPPI-weighted mean of the candidates (mppi), and the run's counts (kept candidates,
    trials whose zero or kept candidate failed, trial steps) are those of the recorded trials (mutations tried:
    mppi taken for argmax, the counts' axes, their starting values)."""
    from conftest import small_runner

    r = small_runner(teacher, "surrogate", "mud")
    cfg = PlannerConfig(samples=4, horizon=3, interval=1, knots=2, mode=mode, temperature=0.5, noise_scale=1.0)
    p = PlannerPolicy(teacher, cfg, seed=5)
    p.bind(r)
    p.start(1)
    p.trials = []
    r.policy = p
    plans = []
    for _ in range(3):
        r.step()
        plans.append(p.plan.copy())
    best = [int(np.argmax(score[:, 0])) for _, score, _ in p.trials]
    noise = np.concatenate([(cand[2:] - cand[1]).ravel() for cand, _, _ in p.trials])  # each environment's stream
    assert 0.7 < noise.std() < 1.3, noise.std()  # --planner.noise-scale 1.0
    for (cand, score, _), plan, b in zip(p.trials, plans, best):
        want = cand[b, 0] if mode == "argmax" else np.einsum("k,kj->j", mppi_weights(score, 0.5)[:, 0], cand[:, 0])
        np.testing.assert_allclose(plan.reshape(-1), want, rtol=1e-5, atol=1e-6)
    s = p.summary()
    kept = np.bincount(best, minlength=4)
    assert s["kept_candidate_counts"] == {"zero": kept[0], "warm_start": kept[1], "sampled": int(kept[2:].sum())}
    assert s["trials_zero_candidate_failed"] == sum(int(f[0, 0]) for _, _, f in p.trials)
    assert s["trials_kept_candidate_failed"] == sum(int(f[b, 0]) for (_, _, f), b in zip(p.trials, best))
    assert s["planning_steps"] == 3 and s["trial_env_steps"] == 3 * 4 * 3 and s["planning_s_per_step"] > 0
    assert s["planning_s_per_step"] == pytest.approx(s["planning_wall_s"] / 3)


def test_two_knots_interpolate_between_the_ends():
    """Two knots over a 5-step horizon: step 1 a quarter of the way (mutation tried: two knots taken as one)."""
    np.testing.assert_allclose(knot_weights(np.array([0, 1, 4]), 5, 2), [[1, 0], [0.75, 0.25], [0, 1]], atol=1e-12)
