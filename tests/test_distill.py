"""Distillation (softtrack distill): the planner's labels, the student's fit, refusals and resume, on the
real teacher, the real planner and the surrogate soil at the smallest sizes that run each path."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from softtrack.distill.config import DistillConfig, DistillInputError
from softtrack.distill.fit import evaluate_loss, fit, loss_fn
from softtrack.env.observations import history_term_slice
from softtrack.planner.config import PlannerConfig
from softtrack.policy.checkpoint import build_actor, load_checkpoint
from softtrack.policy.teachers import load_teacher
from softtrack.study.compare import bootstrap_reduction
from softtrack.teacher import OBS_SLICES

TINY = ["--families", "mud", "--clips", "train:train00@1.5", "train:train08@1.5", "--seconds", "0.3",
        "--rounds", "2", "--planner.samples", "4", "--planner.horizon", "5", "--epochs", "3", "--readout-seeds", "24",
        "--eval-duration", "0.3", "--eval-families", "ground", "mud"]


def _distill(out, *args):
    """`softtrack distill` as a process (its exit status and one-line error)."""
    return subprocess.run([sys.executable, "-m", "softtrack.cli", "distill", "--out", str(out), *args],
                          capture_output=True, text=True, timeout=600)


def _main(capsys, out, *args):
    """`softtrack distill` through the command line's own main, in this process: (status, stdout, stderr)."""
    from softtrack.cli import main

    code = main(["distill", "--out", str(out), *args])
    got = capsys.readouterr()
    return code, got.out, got.err


def test_a_run_that_would_label_dev_or_reserved_clips_is_refused(tmp_path):
    for clips in [("dev",), ("reserved:reserved0_5s",), ("train", "dev:dev0_5s@1.5"), ("x.npz",)]:
        with pytest.raises(DistillInputError, match="training windows only"):
            DistillConfig(clips=clips, out=tmp_path / "d").check()
    r = _distill(tmp_path / "d", "--clips", "train", "reserved@1.5")
    assert r.returncode == 2 and "training windows only" in r.stderr and not (tmp_path / "d").exists()


def test_other_bad_options_are_refused_before_anything_is_written(tmp_path):
    for cfg, words in [(DistillConfig(seed=23), "evaluation seed"),
                       (DistillConfig(planner=PlannerConfig(samples=1)), "at least 2"),
                       (DistillConfig(rounds=0), "--rounds")]:
        with pytest.raises(DistillInputError, match=words):
            cfg.check()


def test_a_fit_step_lowers_the_loss_on_a_fixed_batch():
    """The regression in the bounded action space: the residual's correction towards fixed labels."""
    teacher = load_teacher()
    actor = build_actor(teacher.torch_module(), seed=3)
    rng = np.random.default_rng(0)
    x = rng.standard_normal((256, 967)).astype(np.float32)
    y = np.zeros((256, 29), np.float32)
    y[:, np.flatnonzero(actor.leg_mask.numpy() > 0)] = np.tanh(x[:, :12]) * 0.5  # a function of the inputs
    with torch.no_grad():
        before = float(loss_fn(actor, torch.from_numpy(x), torch.from_numpy(y)))
    assert before == pytest.approx(float((y ** 2).mean()))  # the start is the teacher: zero correction
    keep = np.ones(256, bool)
    res = fit(actor, x, y, keep, ~keep, epochs=5, batch=64, lr=1e-3, weight_decay=0.0, seed=0)
    after = evaluate_loss(actor, x, y)["loss"]
    assert after < 0.8 * before, (before, after)
    assert [c["epoch"] for c in res["curve"]] == [1, 2, 3, 4, 5] and res["curve"][-1]["train_loss"] < before
    # the same fit again from the same start gives the same weights (seeded batches)
    again = build_actor(teacher.torch_module(), seed=3)
    fit(again, x, y, keep, ~keep, epochs=5, batch=64, lr=1e-3, weight_decay=0.0, seed=0)
    for a, b in zip(actor.residual_parameters(), again.residual_parameters()):
        assert torch.equal(a, b)
    # early stopping: the kept weights are those of the epoch with the lowest held-out loss
    held = np.arange(256) >= 192
    x[held] = rng.standard_normal((64, 967)).astype(np.float32) * 3  # held-out rows unlike the fitted ones
    third = build_actor(teacher.torch_module(), seed=3)
    res = fit(third, x, y, ~held, held, epochs=6, batch=64, lr=3e-3, weight_decay=0.0, seed=0, select="best-heldout")
    losses = [c["heldout_loss"] for c in res["curve"]]
    assert res["kept_epoch"] == 1 + int(np.argmin(losses))
    assert res["heldout"]["loss"] == pytest.approx(min(losses), rel=1e-6)


def test_the_fit_never_sees_its_held_out_rows():
    """Held-out labels set to NaN: a fit that trains on them stops with a non-finite loss (mutations tried:
    training on every row, on the held-out rows, the batches drawn from all rows)."""
    from softtrack.errors import RunError

    actor = build_actor(load_teacher().torch_module(), seed=3)
    rng = np.random.default_rng(2)
    x = rng.standard_normal((96, 967)).astype(np.float32)
    y = np.zeros((96, 29), np.float32)
    held = np.arange(96) % 3 == 0
    y[held] = np.nan
    res = fit(actor, x, y, ~held, held, epochs=2, batch=16, lr=1e-3, weight_decay=0.0, seed=0)
    assert res["held_in_labels"] == 64 and res["held_out_labels"] == 32
    assert all(np.isfinite(c["train_loss"]) for c in res["curve"])
    with pytest.raises(RunError, match="non-finite"):  # the check bites when the rows are seen
        fit(build_actor(load_teacher().torch_module(), seed=3), x, y, np.ones(96, bool), held, epochs=1,
            batch=16, lr=1e-3, weight_decay=0.0, seed=0)


def test_repeatability_ceilings_by_hand():
    """The ceilings (1 - E|a - b|^2 / 2 Var a) on labels where they are not all 1, computed by hand: two windows
    of two states, one leg joint. Whole: Var 20, E|a-b|^2 8 -> 0.8; window means (2, 6) vs (3, 5) about 4 ->
    1 - 2/16; within windows (-1, 1, -1, 1) vs (-2, 2, 0, 0) -> 1 - 4/8. ``repeatability`` reads the legs
    only (the other joints hold unrelated values here)."""
    a = np.array([[1.0], [3.0], [5.0], [7.0]])
    b = np.array([[1.0], [5.0], [5.0], [5.0]])
    split = _experiment("window_transfer").split_ceilings(a, b, np.array([0, 0, 1, 1]))
    assert split["ceiling_r2"] == pytest.approx(0.8)
    assert split["ceiling_r2_window_means"] == pytest.approx(0.875)
    assert split["ceiling_r2_within_windows"] == pytest.approx(0.5)
    legs = np.flatnonzero(build_actor(load_teacher().torch_module()).leg_mask.numpy() > 0)
    a29, b29 = np.random.default_rng(0).standard_normal((2, 4, 29)) * 9
    a29[:, legs], b29[:, legs] = 0.0, 0.0
    a29[:, legs[3]], b29[:, legs[3]] = a[:, 0], b[:, 0]
    rep = _experiment("label_repeatability").repeatability(a29, b29)
    assert rep["ceiling_r2"] == pytest.approx(0.8) and rep["r2_of_b_predicting_a"] == pytest.approx(0.6)
    assert rep["labels"] == 4 and rep["mean_abs_difference"] == pytest.approx(4 / 48)


def test_bootstrap_interval_of_a_paired_reduction():
    b = bootstrap_reduction(np.array([10, 12, 9, 11]), np.array([5, 6, 4, 6]))
    assert b["reduction"] == pytest.approx(1 - 21 / 42)
    assert 0 < b["ci95"][0] <= b["reduction"] <= b["ci95"][1] < 1 and b["above_zero"]
    worse = bootstrap_reduction(np.array([10, 12, 9, 11]), np.array([12, 11, 13, 9]))
    assert worse["ci95"][0] < 0 and not worse["above_zero"]


def test_distill_labels_fits_checkpoints_and_runs_the_protocol_then_resumes(tmp_path, capsys):
    out = tmp_path / "d"
    code, _, err = _main(capsys, out, *TINY)
    assert code == 0, err[-3000:]
    state = json.loads((out / "distill.json").read_text())
    assert [len(x["chunks"]) for x in state["rounds"]] == [1, 1]
    assert [x["chunks"][0]["acting"] for x in state["rounds"]] == ["planner", "student"]
    with np.load(out / state["rounds"][0]["chunks"][0]["dir"] / "labels.npz") as z:
        clips = set(z["clip"].tolist())
        assert clips == {"train00@1.5", "train08@1.5"}
        assert z["inputs"].shape[1] == 967 and z["label"].shape[1] == 29 and len(z["label"]) == 2 * 15
        legs = build_actor(load_teacher().torch_module()).leg_mask.numpy() > 0
        assert np.abs(z["label"][:, ~legs]).max() == 0 and np.abs(z["label"][:, legs]).max() <= 1.0
        assert np.abs(z["label"]).max() > 0  # the planner corrected something
        # the candidate inputs recorded beside the labels: the teacher's observation is the one the
        # student's newest history sample came from, and the reference 5 frames ahead is the joint
        # command the teacher is given 5 steps later (the command is not corrupted)
        assert z["teacher_obs"].shape == (30, 154) and z["reference_ahead"].shape == (30, 105)
        assert z["state"].shape == (30, (7 + 29) + (6 + 29))  # qpos, qvel: free joint and 29 joints
        newest = z["inputs"][:, history_term_slice("joint_pos")].reshape(30, -1, 29)[:, -1]
        np.testing.assert_array_equal(newest, z["teacher_obs"][:, OBS_SLICES["dof_pos"]])
        ahead, later = z["reference_ahead"].reshape(15, 2, 105), z["teacher_obs"].reshape(15, 2, 154)
        np.testing.assert_allclose(ahead[:10, :, 6:35], later[5:, :, OBS_SLICES["motion_command"]][..., :29], atol=1e-6)
        # the soil under each foot: a loaded foot stands at the bottom of its footprint (the lowest surface in
        # its window within 3 cm of the sole) and the mud around it stands above the sole (the foot sank)
        soil = z["soil_under_feet"]
        assert soil.shape == (30, 2 + 2 * 25)
        windows = soil[:, 2:].reshape(30, 2, 25)
        loaded = soil[:, :2] > 50.0
        assert loaded.any()
        assert np.all(windows.min(-1)[loaded] <= 0.03) and windows.max(-1)[loaded].max() > 0.02
    # round 1's student acted: its recorded corrections are those of round 0's checkpoint
    with np.load(out / state["rounds"][1]["chunks"][0]["dir"] / "labels.npz") as z:
        assert np.abs(z["student"]).max() > 0
    fit1 = state["rounds"][1]["fit"]
    assert fit1["held_out_labels"] == 30 and fit1["held_in_labels"] == 30  # train08 held out, both rounds
    # which window was held out: the round's held-out loss is the checkpoint's loss on train08's labels
    # (the counts are symmetric, so a swapped split would pass them; mutation tried: ~held_out held out)
    rows = [np.load(out / c["dir"] / "labels.npz") for rr in state["rounds"][:2] for c in rr["chunks"]]
    inputs, label = (np.concatenate([z[k] for z in rows]) for k in ("inputs", "label"))
    on08 = np.concatenate([[n.startswith("train08") for n in z["clip"]] for z in rows])
    student = build_actor(load_teacher().torch_module())
    student.load_residual(load_checkpoint(out / state["rounds"][1]["checkpoint"])["residual"])
    assert fit1["heldout"]["loss"] == pytest.approx(evaluate_loss(student, inputs[on08], label[on08])["loss"], rel=1e-5)
    assert fit1["train"]["loss"] == pytest.approx(evaluate_loss(student, inputs[~on08], label[~on08])["loss"], rel=1e-5)
    ck = load_checkpoint(out / state["final_checkpoint"])
    assert ck["distill"]["clips"] == ["train:train00@1.5", "train:train08@1.5"] and ck["critic"] == {}
    comp = json.loads((out / "comparison.json").read_text())
    assert len(comp["gates"]) == 5 and comp["readout"]["seeds"] == [24]
    html = (out / "distill.html").read_text()
    assert "Multi-seed readout" in html and "The five gates at seed 23" in html and "None" not in html
    ev = json.loads((out / "protocol" / "student-round1_s23" / "evaluation.json").read_text())
    assert ev["policy"]["policy"] == "residual" and set(ev["families"]) == {"ground", "mud"}
    # a second invocation refuses to overwrite; --resume keeps everything (nothing relabelled)
    code, _, err = _main(capsys, out, *TINY)
    assert code == 2 and "--resume" in err
    mtime = (out / state["rounds"][0]["chunks"][0]["dir"] / "labels.npz").stat().st_mtime_ns
    code, stdout, err = _main(capsys, out, *TINY, "--resume", "--host-threads", "2")  # how fast: not registered
    assert code == 0, err[-2000:]
    assert "round 0: kept" in stdout and "round 1: kept" in stdout
    assert (out / state["rounds"][0]["chunks"][0]["dir"] / "labels.npz").stat().st_mtime_ns == mtime
    code, _, err = _main(capsys, out, *TINY[:-2], "--eval-families", "ground", "sand", "--resume")
    assert code == 2 and "eval_families" in err
    # more rounds extend the registered run: round 2 labels with round 1's student, the protocol judges round 2
    code, _, err = _main(capsys, out, *[("3" if a == "2" and TINY[i - 1] == "--rounds" else a)
                                         for i, a in enumerate(TINY)], "--resume")
    assert code == 0, err[-2000:]
    plan = json.loads((out / "plan.json").read_text())
    assert plan["extensions"][0]["rounds"] == [2, 3] and plan["options"]["rounds"] == 3
    state = json.loads((out / "distill.json").read_text())
    assert len(state["rounds"]) == 3 and state["final_checkpoint"] == "checkpoints/round2.pt"
    assert (out / "protocol" / "student-round2_s23" / "evaluation.json").is_file()
    assert (out / "protocol" / "comparison-round1.json").is_file()
    # another run starts from these labels: it fits (early stopping) and labels nothing of its own
    code, _, err = _main(capsys, tmp_path / "e", *TINY, "--labels-from", str(out), "--no-protocol")
    assert code == 0, err[-2000:]
    e = json.loads((tmp_path / "e" / "distill.json").read_text())
    assert [c["imported_from"] for r in e["rounds"] for c in r["chunks"]] == [str(out.resolve())] * 2
    assert not (tmp_path / "e" / "labels").exists() and e["rounds"][1]["fit"]["select"] == "best-heldout"
    reg = json.loads((tmp_path / "e" / "plan.json").read_text())["options"]
    assert len(reg["labels_from_chunks"]) == 3  # the source run's three chunks, by SHA256


def test_a_chained_label_is_the_mean_of_independent_planners_sharing_one_trial_world():
    """--chains 2: on the same states (the student acts, so labels do not move the robot), the label is the
    mean of two planners' corrections, and each chain's correction is what that planner alone gives: the
    chains share the trial environments without touching each other's plans."""
    from conftest import small_runner
    from softtrack.distill.config import CHAIN_SEED_STRIDE
    from softtrack.distill.labels import LabelingPolicy
    from softtrack.eval.policies import ResidualPolicy
    from softtrack.planner.sampling import PlannerPolicy

    teacher = load_teacher()
    cfg = PlannerConfig(samples=4, horizon=3, interval=2, noise_scale=1.0)
    seeds = [7, 7 + CHAIN_SEED_STRIDE]

    def labels(chain_seeds):
        r = small_runner(teacher, "surrogate", "mud")
        student = ResidualPolicy.with_actor(build_actor(teacher.torch_module()), teacher, {})
        lab = LabelingPolicy(student, [PlannerPolicy(teacher, cfg, s) for s in chain_seeds], expert_acts=False)
        lab.bind(r)
        lab.start(1)
        r.policy = lab
        for _ in range(4):
            r.step()
        return np.stack(lab.labels), lab

    both, lab = labels(seeds)
    alone = [labels([s])[0] for s in seeds]
    assert not np.array_equal(alone[0], alone[1])  # two chains disagree: the mean is not either one
    np.testing.assert_allclose(both, (alone[0] + alone[1]) / 2, atol=1e-6)
    assert lab.info()["chains"] == 2 and lab.summary()["chains"] == 2


@pytest.mark.parametrize("center", ["student", "planner"])
def test_student_centred_labels_perturb_the_students_correction(center):
    """--label-center student: with K = 2 and argmax, a planning step chooses between the zero correction and
    the acting student's own leg correction, so every label is one of those two; centred on the planner
    (its plan starts at zero) every label is zero. The student here has a nonzero correction."""
    from conftest import small_runner
    from softtrack.distill.labels import LabelingPolicy
    from softtrack.eval.policies import ResidualPolicy
    from softtrack.planner.sampling import PlannerPolicy

    teacher = load_teacher()
    actor = build_actor(teacher.torch_module())
    with torch.no_grad():
        actor.extra[-1].bias.fill_(0.4)  # a student that corrects the legs
    r = small_runner(teacher, "surrogate", "mud")
    student = ResidualPolicy.with_actor(actor, teacher, {})
    lab = LabelingPolicy(student, PlannerPolicy(teacher, PlannerConfig(samples=2, horizon=3, interval=1), 3),
                         expert_acts=False, center=center)
    lab.bind(r)
    lab.start(1)
    r.policy = lab
    for _ in range(4):
        r.step()
    legs = actor.leg_mask.numpy() > 0
    label, own = np.concatenate(lab.labels)[:, legs], np.concatenate(lab.student_corr)[:, legs]
    assert np.abs(own).min() > 0.1
    zero = np.all(label == 0, axis=1)
    if center == "planner":
        assert zero.all()
    else:
        same = np.all(np.abs(label - own) < 1e-5, axis=1)
        assert np.all(zero | same) and same.any()


def test_a_setting_added_after_registration_counts_as_unchanged_only_at_its_default():
    from softtrack.distill.run import _MISSING, _same

    old = {"planner": {"samples": 16}, "rounds": 2}
    assert _same(old["planner"], {"samples": 16, "noise": "per-step"}, {"samples": 16, "noise": "per-step"})
    assert not _same(old["planner"], {"samples": 16, "noise": "common"}, {"samples": 16, "noise": "per-step"})
    assert not _same(old["planner"], {"samples": 8, "noise": "per-step"}, {"samples": 16, "noise": "per-step"})
    assert _same(_MISSING, None, None) and not _same(_MISSING, ["abc"], None)


def _experiment(name):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parent.parent / "experiments" / f"{name}.py"
    sys.path.insert(0, str(path.parent))  # window_transfer imports distill_loco beside it
    try:
        spec = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    finally:
        sys.path.remove(str(path.parent))
    return mod


def test_label_repeatability_runs_on_the_soil_and_window_transfer_reads_it(tmp_path):
    """experiments/label_repeatability.py labels on the soil it is given (until 2026-12-21 it ran rigid ground
    whatever --family said): the run's config names the surrogate and the soil under the feet is recorded. Two
    planners on one random stream (--twin-seed-offset 0) label alike, so window_transfer.py's repeatability
    ceilings, of the whole label, the window means and the part within windows, are all 1."""
    out = tmp_path / "lr"
    _experiment("label_repeatability").main(
        ["teacher", str(out), "--family", "mud", "--clips", "train:train00", "train:train08", "--seconds", "0.12",
         "--samples", "4", "--horizon", "4", "--acting", "planner", "--twin-seed-offset", "0", "--seed", "104"])
    assert json.loads((out / "run" / "config.json").read_text())["soil"]["backend"] == "surrogate"
    rep = json.loads((out / "repeatability.json").read_text())
    assert rep["soil"] == "surrogate" and rep["acting"] == "planner" and rep["r2_of_b_predicting_a"] == 1.0
    with np.load(out / "labels.npz") as z:
        assert z["labels"].shape == (2, len(z["label"]), 29) and set(z["clip"]) == {"train00", "train08"}
        assert np.abs(z["soil_under_feet"][:, :2]).max() > 0  # the feet's soil force: on rigid ground all zero
    res = tmp_path / "wt.json"
    _experiment("window_transfer").main([str(res), "--set", f"a={out / 'labels.npz'}", "--running-mean-s", "0.5"])
    split = json.loads(res.read_text())["sets"]["a"]["repeatability_split"]
    assert split == pytest.approx({"window_means_correlation": 1.0, "ceiling_r2_window_means": 1.0,
                                   "ceiling_r2_within_windows": 1.0, "ceiling_r2": 1.0})
