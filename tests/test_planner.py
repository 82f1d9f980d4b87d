"""The planner (planner/): exact clones of the real environments, and K = 1 is the teacher.

Real cases, small: one or two environments, rigid ground and the surrogate, under a second of robot
time per check (the K = 1 evaluation: 1 s).
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import small_runner
from softtrack.eval.evaluate import EvaluateConfig, run_evaluation
from softtrack.planner.config import PlannerConfig, PlannerInputError
from softtrack.planner.sampling import PlannerPolicy, knot_weights
from softtrack.planner.trials import TrialWorld
from softtrack.policy.teachers import load_teacher
from softtrack.soil.config import SoilConfig


@pytest.fixture(scope="module")
def teacher():
    return load_teacher(None)


@pytest.mark.parametrize("backend,family", [("rigid", "ground"), ("surrogate", "mud")])
def test_clone_and_replay_is_bit_exact(teacher, backend, family):
    """Clone the real state into the trial host (3 copies), replay the zero correction for a few steps
    with the teacher on each trial's own observations: every copy's state equals the real environment's
    next states bit for bit, observations and soil included."""
    r = small_runner(teacher, backend, family)
    for _ in range(5):  # away from the reset state: moving, soil loaded
        r.step()
    if backend == "surrogate":
        assert r.coupling is not None and r.coupling.soil.height.min() < 0  # footprints exist: a real soil state
    w = TrialWorld(r, 3)
    w.load()
    for t in range(6):
        inp = r.policy_input()
        if t == 0:
            np.testing.assert_array_equal(w.observation()[:1], inp.teacher)
        action = teacher.act(inp.teacher)
        trial_obs = w.observation()
        for k in range(3):
            assert np.array_equal(trial_obs[k], inp.teacher[0]), f"observation of copy {k} differs at step {t}"
        w.step(teacher.act(trial_obs))
        r.policy = lambda _inp, a=action: a
        r.step()
        real = r.host.buffers["qstate"][0]
        for k in range(3):
            assert np.array_equal(w.host.buffers["qstate"][k], real), f"copy {k} left the real state at step {t}"
        if backend == "surrogate":
            soil, ts = r.coupling.soil, w.coupling.soil
            for k in range(3):
                assert np.array_equal(ts.height[k], soil.height[0])
                assert np.array_equal(ts.wrench[k], soil.wrench[0])
    assert not w.failed.any()


def test_clone_detects_a_changed_state(teacher):
    """The bit-exact check can fail: a trial whose state is nudged by 1e-12 leaves the real path."""
    r = small_runner(teacher, "rigid", "ground")
    for _ in range(3):
        r.step()
    w = TrialWorld(r, 1)
    w.load()
    w.host.datas[0].qvel[0] += 1e-12
    a = teacher.act(r.policy_input().teacher)
    w.step(a)
    r.policy = lambda _inp: a
    r.step()
    assert not np.array_equal(w.host.buffers["qstate"][0], r.host.buffers["qstate"][0])


def test_k1_planner_reproduces_the_teacher_evaluation(tmp_path):
    """--policy planner with K = 1 (the zero correction alone, planned through the whole machinery) gives
    the teacher's evaluation.json numbers exactly, observation noise on, on rigid ground and the surrogate."""
    common = dict(families=("ground", "mud"), clips=("dev:dev0_5s",), duration=1.0, seed=23,
                  soil=SoilConfig(backend="surrogate"))
    a = run_evaluation(EvaluateConfig(policy="teacher", out=tmp_path / "t", **common), progress=False)
    b = run_evaluation(EvaluateConfig(policy="planner", planner=PlannerConfig(samples=1, horizon=4, interval=2),
                                      out=tmp_path / "p", **common), progress=False)
    assert b["privileged"] is True and b["policy"]["privileged"] is True
    assert b["planner"]["planning_steps"] == 25
    for f in common["families"]:
        fa, fb = dict(a["families"][f]), dict(b["families"][f])
        assert fa == fb, f
    qa = a["_runner"].log.view()["qstate"]
    qb = b["_runner"].log.view()["qstate"]
    assert np.array_equal(qa, qb)


def test_planner_changes_actions_and_stays_in_the_bound(teacher):
    """K = 4 on mud: corrections only on the twelve leg joints, inside the residual's bound of 1.0;
    the zero candidate is candidate 0 and a planning step's draws are seeded by (seed, step)."""
    r = small_runner(teacher, "surrogate", "mud")
    p = PlannerPolicy(teacher, PlannerConfig(samples=4, horizon=3, interval=1, noise_scale=1.0), seed=5)
    p.bind(r)
    p.start(1)
    p.trials = []  # record every candidate's score (the action-value probe's data)
    r.policy = p
    for _ in range(4):
        r.step()
    corr = np.stack([c for _, c in p.parts])
    # argmax: the applied correction is the best-scoring recorded candidate's
    assert len(p.trials) == 4 and p.trials[0][0].shape == (4, 1, 12) and p.trials[0][1].shape == (4, 1)
    for (cand, score, _), c in zip(p.trials, corr):
        assert np.all(cand[0] == 0)
        np.testing.assert_allclose(c[0, p.legs], p.bound * np.tanh(cand[np.argmax(score[:, 0]), 0]), atol=1e-6)
    legs = np.zeros(29, bool)
    legs[p.legs] = True
    assert np.all(corr[..., ~legs] == 0) and np.all(np.abs(corr) <= 1.0)
    assert p.plans == 4 and p.trial_env_steps == 4 * 4 * 3
    c1, c2 = p.candidates(), p.candidates()
    assert np.all(c1[0] == 0) and np.array_equal(c1, c2)


@pytest.mark.parametrize("warm_start", ["none", "shift"])
def test_without_a_warm_start_and_with_common_noise_a_correction_is_a_function_of_the_state(teacher, warm_start):
    """warm_start none + noise common: a planner that has planned five steps and a fresh one with the same
    seed give the same correction from the same state (labels for distillation); with the warm start the
    earlier plans change it (the check can fail)."""
    r = small_runner(teacher, "surrogate", "mud")
    cfg = PlannerConfig(samples=4, horizon=3, interval=1, noise_scale=1.0, noise="common", warm_start=warm_start)
    old = PlannerPolicy(teacher, cfg, seed=5)
    old.bind(r)
    old.start(1)
    r.policy = old
    for _ in range(5):
        r.step()
    fresh = PlannerPolicy(teacher, cfg, seed=5)
    fresh.bind(r)
    fresh.start(1)
    inp = r.policy_input()
    a, b = old(inp), fresh(inp)
    assert np.abs(old.parts[-1][1]).max() > 0  # it corrected something
    assert np.array_equal(a, b) == (warm_start == "none")
    counts, steps = old.summary()["kept_candidate_counts"], old.summary()["planning_steps"]
    assert counts["zero"] + counts["warm_start"] + counts["sampled"] == steps == 6  # one kept candidate per step


def test_a_large_effort_weight_keeps_the_zero_correction(teacher):
    """--planner.effort-weight: the score charges the correction's size, so at a weight no tracking gain can
    pay for, every planning step keeps candidate 0 (the teacher alone); at zero it corrects."""
    for weight, corrects in ((1e6, False), (0.0, True)):
        r = small_runner(teacher, "surrogate", "mud")
        p = PlannerPolicy(teacher, PlannerConfig(samples=4, horizon=3, interval=1, noise_scale=1.0,
                                                 effort_weight=weight), seed=5)
        p.bind(r)
        p.start(1)
        r.policy = p
        for _ in range(3):
            r.step()
        assert (np.abs(np.stack([c for _, c in p.parts])).max() > 0) == corrects
        assert (p.summary()["kept_candidate_counts"]["zero"] == 3) == (not corrects)


def test_knots_and_options():
    w = knot_weights(np.arange(5), 5, 3)
    np.testing.assert_allclose(w.sum(1), 1.0)
    np.testing.assert_allclose(w[[0, 2, 4]], np.eye(3))
    with pytest.raises(PlannerInputError, match="--planner.samples"):
        PlannerConfig(samples=0).check()
    with pytest.raises(PlannerInputError, match="--planner.warm-start"):
        PlannerConfig(warm_start="previous").check()
    with pytest.raises(PlannerInputError, match="--planner.knots"):
        PlannerConfig(horizon=3, knots=4).check()


def test_cli_planner_mppi_records_its_options_and_says_privileged(tmp_path, capsys):
    """`softtrack evaluate --policy planner --planner.*` records its options in config.json, marks the
    evaluation privileged and prints so."""
    import json

    from softtrack.cli import main

    out = tmp_path / "m"
    rc = main(["evaluate", "--policy", "planner", "--planner.samples", "3", "--planner.horizon", "2",
               "--planner.mode", "mppi", "--planner.temperature", "0.5", "--families", "ground",
               "--clips", "dev:dev0_5s", "--duration", "0.2", "--out", str(out)])
    assert rc == 0
    assert "privileged: true" in capsys.readouterr().out
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["planner"]["samples"] == 3 and cfg["planner"]["mode"] == "mppi"
    ev = json.loads((out / "evaluation.json").read_text())
    assert ev["privileged"] is True and ev["planner"]["planning_steps"] == 5


def test_the_planner_acts_in_mpm_with_a_surrogate_model_soil_that_follows_it(tmp_path):
    """MPM has no exact snapshot, so the planner's trials run on a surrogate stepped beside it with the
    real robot's link states: it ticks with the real soil, the real feet press it, and the evaluation
    says which model it planned on."""
    import json

    from softtrack.cli import main

    out = tmp_path / "mpm"
    assert main(["evaluate", "--policy", "planner", "--planner.samples", "2", "--planner.horizon", "2",
                 "--soil", "mpm", "--voxel", "0.08", "--depth", "0.06", "--families", "sand", "--clips", "dev:dev0_5s",
                 "--duration", "0.1", "--out", str(out)]) == 0
    ev = json.loads((out / "evaluation.json").read_text())
    pl = ev["planner"]
    assert ev["soil_backend"] == "mpm" and ev["privileged"] is True and pl["planning_steps"] == 3
    assert pl["model_soil"].startswith("surrogate preset mpm_voxel0.01_v2")
    assert pl["model_soil_ticks"] == 20  # every real tick of the 0.1 s (4 ticks per control step)
    assert 0.0 < pl["model_soil_max_sinkage_m"] < 0.06  # the real feet pressed the model, not through its bed


def test_common_random_numbers_repeat_the_perturbations_at_every_planning_step(teacher):
    """--planner.noise common: the sampled candidates differ from the warm start by the same draws at every
    planning step; per-step draws differ between steps (and repeat for the same seed and step)."""
    def perturbations(noise: str, seed: int = 5) -> list[np.ndarray]:
        p = PlannerPolicy(teacher, PlannerConfig(samples=5, noise=noise), seed=seed)
        p.start(2)
        out = []
        for step in range(3):
            p.plans = step
            c = p.candidates()
            out.append(c[2:] - c[1])
        return out

    common, per_step = perturbations("common"), perturbations("per-step")
    assert np.array_equal(common[0], common[2]) and np.abs(common[0]).max() > 0
    assert not np.array_equal(per_step[0], per_step[1])
    assert np.array_equal(per_step[1], perturbations("per-step")[1])
    with pytest.raises(PlannerInputError, match="per-step or common"):
        PlannerConfig(noise="sometimes").check()
