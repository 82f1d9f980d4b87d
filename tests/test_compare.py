"""`softtrack compare`: the multi-seed report card, on the real teacher, the shipped residual and the surrogate
soil at the smallest sizes that run each path (two seeds, two families, two seconds per clip: the teacher fails
on mud in them)."""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from softtrack.distill.config import DistillConfig
from softtrack.distill.protocol import run_protocol
from softtrack.policy.checkpoint import shipped_policy_path
from softtrack.study.compare import bootstrap_mean, bootstrap_reduction, first_failure_times
from softtrack.study.gates import pooled_soil_failures, usefulness_gates

SMALL = ["--seeds", "24,25", "--families", "ground", "mud", "--clips", "dev", "--duration", "2"]


def _enumerated_reductions(b, c, paired=True):
    """Every equally likely resample of the seeds, by hand: 1 - sum(c) / sum(b) over each index tuple (pairs kept
    together, or the baseline's and the candidate's indices drawn apart)."""
    n = len(b)
    out = []
    for ib in itertools.product(range(n), repeat=n):
        for ic in ([ib] if paired else itertools.product(range(n), repeat=n)):
            tb, tc = sum(b[i] for i in ib), sum(c[i] for i in ic)
            if tb > 0:
                out.append(1 - tc / tb)
    return out


def test_the_interval_is_the_paired_seed_bootstrap_computed_by_hand():
    """Two seeds: each of the four resamples has probability 1/4 > 2.5 %, so the 95 % interval is exactly the
    smallest and largest resampled reduction. The numbers are chosen so that an unpaired bootstrap (baseline and
    candidate resampled apart) or one that resamples episodes gives another interval."""
    b, c = [10, 2], [5, 2]
    got = bootstrap_reduction(b, c)
    paired = _enumerated_reductions(b, c)
    assert got["reduction"] == pytest.approx(1 - 7 / 12)
    assert got["ci95"] == pytest.approx([min(paired), max(paired)])  # [0, 0.5]
    unpaired = _enumerated_reductions(b, c, paired=False)
    assert [min(unpaired), max(unpaired)] != pytest.approx([min(paired), max(paired)])  # [-1.5, 0.8]
    m = bootstrap_mean([0.2, 0.5])
    assert m["mean"] == pytest.approx(0.35) and m["ci95"] == pytest.approx([0.2, 0.5])


def test_time_to_first_failure_adds_the_episodes_before_it():
    eps = [{"family": "mud", "clip": "a", "episode": 0, "end": "reference_end", "age_s": 5.0},
           {"family": "mud", "clip": "a", "episode": 1, "end": "failure", "age_s": 1.5},
           {"family": "mud", "clip": "a", "episode": 2, "end": "failure", "age_s": 0.5},
           {"family": "mud", "clip": "b", "episode": 0, "end": "time_limit", "age_s": 10.0},
           {"family": "sand", "clip": "a", "episode": 0, "end": "failure", "age_s": 2.25}]
    assert first_failure_times(eps, 10.0) == {"mud": {"a": 6.5, "b": 10.0}, "sand": {"a": 2.25}}


def _compare(tmp_path, name, *args, popen=False):
    argv = [sys.executable, "-m", "softtrack.cli", "compare", "soil-residual-v2", *SMALL, "--out", str(tmp_path / name),
            *args]
    if popen:
        return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                start_new_session=True)
    return subprocess.run(argv, capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    """One uninterrupted comparison on two worker processes."""
    tmp = tmp_path_factory.mktemp("compare")
    r = _compare(tmp, "a", "--workers", "2")
    assert r.returncode == 0, r.stderr[-3000:] + r.stdout[-3000:]
    return tmp, r.stdout


def test_compare_pairs_seeds_gates_each_and_pools_with_the_bootstrap(compared):
    tmp, out = compared
    doc = json.loads((tmp / "a" / "comparison.json").read_text())
    c = doc["policies"]["soil-residual-v2"]
    ev = {(p, s): json.loads((tmp / "a" / "evaluations" / f"{p}_s{s}" / "evaluation.json").read_text())
          for p in ("teacher", "soil-residual-v2") for s in (24, 25)}
    b = [pooled_soil_failures(ev[("teacher", s)]["families"]) for s in (24, 25)]
    s_ = [pooled_soil_failures(ev[("soil-residual-v2", s)]["families"]) for s in (24, 25)]
    assert c["pooled_soil_failures"]["baseline"] == b and c["pooled_soil_failures"]["candidate"] == s_
    paired = _enumerated_reductions(b, s_)
    assert c["pooled_soil_failures"]["ci95"] == pytest.approx([min(paired), max(paired)])
    for s in (24, 25):  # each seed's five gates, as the study computes them, numbered as the report numbers them
        want = usefulness_gates(ev[("teacher", s)]["families"], ev[("soil-residual-v2", s)]["families"],
                                doc["gate_thresholds"])
        got = c["per_seed"][str(s)]["gates"]
        assert [g["pass"] for g in got] == [g["pass"] for g in want]
        assert [g["number"] for g in got] == [1, 2, 3, 4, 5]
    r = [ev[("soil-residual-v2", s)]["families"]["mud"]["root_rmse_m"] - ev[("teacher", s)]["families"]["mud"]["root_rmse_m"]
         for s in (24, 25)]
    assert c["families"]["mud"]["root_rmse_m"]["difference"]["mean"] == pytest.approx(np.mean(r))
    assert "time_to_first_failure_s" in c["families"]["mud"]
    assert (tmp / "a" / "comparison.html").is_file() and (tmp / "a" / "figures" / "paired_failures.png").is_file()
    assert "pooled soil failures" in out and "wrote" in out
    cfg = json.loads((tmp / "a" / "evaluations" / "teacher_s24" / "config.json").read_text())
    assert cfg["obs_noise"] is True and cfg["soil"]["backend"] == "surrogate" and cfg["seed"] == 24
    mask = os.umask(0)
    os.umask(mask)
    modes = {str(f.relative_to(tmp)): oct(f.stat().st_mode & 0o777) for f in (tmp / "a").rglob("*") if f.is_file()}
    assert len(modes) > 20 and set(modes.values()) == {oct(0o666 & ~mask)}, modes  # as a plain open() makes them


def test_distills_readout_is_compares_own_numbers(compared, tmp_path):
    """`softtrack distill`'s readout calls the same function on its own evaluations of the same settings: the
    shipped v2 residual read out by the distillation protocol gives compare's numbers, interval included."""
    tmp, _ = compared
    doc = json.loads((tmp / "a" / "comparison.json").read_text())["policies"]["soil-residual-v2"]
    cfg = DistillConfig(out=tmp_path / "d", readout_seeds=(24, 25), eval_families=("ground", "mud"),
                        eval_duration=2.0)
    ro = run_protocol(cfg, shipped_policy_path("soil-residual-v2"), progress=False)["readout"]
    assert ro["teacher_pooled_soil_failures"] == doc["pooled_soil_failures"]["baseline"]
    assert ro["student_pooled_soil_failures"] == doc["pooled_soil_failures"]["candidate"]
    assert ro["reduction"] == doc["pooled_soil_failures"]["reduction"] and ro["ci95"] == doc["pooled_soil_failures"]["ci95"]
    assert ro["comparison"]["families"] == json.loads(json.dumps(doc["families"]))
    # the gate verdicts at seed 23, recomputed here from the protocol's own evaluation files
    full = json.loads((tmp_path / "d" / "comparison.json").read_text())
    ev23 = {p: json.loads((tmp_path / "d" / "protocol" / f"{p}_s23" / "evaluation.json").read_text())["families"]
            for p in ("teacher", "student-soil-residual-v2")}
    want = usefulness_gates(ev23["teacher"], ev23["student-soil-residual-v2"], full["gate_thresholds"])
    assert [g["pass"] for g in full["gates"]] == [g["pass"] for g in want]
    assert full["gates_passed"] == sum(g["pass"] for g in want) and full["all_gates_pass"] == all(g["pass"] for g in want)
    assert full["pooled_soil_failures"] == {"teacher": pooled_soil_failures(ev23["teacher"]),
                                            "student": pooled_soil_failures(ev23["student-soil-residual-v2"])}
    assert full["next"].startswith("none: the candidate fails a gate") == (not full["all_gates_pass"])
    assert ro["passes_bar"] is False  # v2 has more failures than the teacher
    # run again: every finished evaluation is reused (not rerun), an unfinished one is run again over it
    keep = tmp_path / "d" / "protocol" / "teacher_s24" / "evaluation.json"
    redo = tmp_path / "d" / "protocol" / "student-soil-residual-v2_s25"
    before = keep.stat().st_mtime_ns
    (redo / "receipt.json").unlink()
    again = run_protocol(cfg, shipped_policy_path("soil-residual-v2"), progress=False)
    assert keep.stat().st_mtime_ns == before and (redo / "receipt.json").is_file()
    assert again["readout"]["reduction"] == ro["reduction"] and again["gates"] == full["gates"]


def test_the_readouts_bar_by_hand():
    """At least 20 % fewer pooled soil failures and an interval above zero (mutations tried: > for >=, or for and,
    the bar's value)."""
    from softtrack.distill.protocol import readout_passes

    assert readout_passes(0.20, True) and readout_passes(0.5, True)
    assert not readout_passes(0.1999, True) and not readout_passes(0.5, False) and not readout_passes(None, True)
    assert not readout_passes(-0.3, True)


def test_an_interrupted_compare_resumes_without_rerunning_what_finished(compared, tmp_path):
    """SIGTERM to the compare process alone, after its first evaluation finished: it stops the running evaluation
    (which keeps a resume point), says how to continue and exits 143; running the same command again keeps the
    finished evaluation untouched, continues the interrupted one from its resume point where it had one, and ends
    with the uninterrupted run's comparison. A changed setting is not mistaken for a finished run."""
    tmp, _ = compared
    p = _compare(tmp_path, "b", popen=True)
    first = tmp_path / "b" / "evaluations" / "teacher_s24" / "receipt.json"
    second = tmp_path / "b" / "evaluations" / "teacher_s25"
    t0 = time.time()
    while not (first.is_file() and '"ok"' in first.read_text() and (second / "config.json").is_file()):
        assert p.poll() is None and time.time() - t0 < 600, p.stdout.read()[-3000:]
        time.sleep(0.05)
    time.sleep(2.0)  # the second evaluation is stepping
    p.send_signal(signal.SIGTERM)
    out, _ = p.communicate(timeout=300)
    assert p.returncode == 128 + signal.SIGTERM, out[-3000:]
    assert "interrupted by SIGTERM" in out and "run the same command again" in out, out[-2000:]
    assert not (tmp_path / "b" / "comparison.json").exists()
    had_point = (second / "resume.json").is_file()
    stamp = first.read_text()
    r = _compare(tmp_path, "b")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "already finished" in r.stdout and first.read_text() == stamp
    if had_point:  # continued, not rerun
        assert json.loads((second / "receipt.json").read_text())["resumed_from_step"] > 0
    a = json.loads((tmp / "a" / "comparison.json").read_text())["policies"]
    b = json.loads((tmp_path / "b" / "comparison.json").read_text())["policies"]
    assert a == b
    r = _compare(tmp_path, "b", "--duration", "0.25")  # other settings: every evaluation runs again
    assert r.returncode == 0 and "0 already finished" in r.stdout, r.stdout


def test_compare_help_names_every_option():
    r = subprocess.run([sys.executable, "-m", "softtrack.cli", "compare", "--help"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0
    for opt in ("--baseline", "--seeds", "--workers", "--executor", "--draws", "--families", "--duration"):
        assert opt in r.stdout
    assert Path(shipped_policy_path("soil-residual-v2")).is_file()


@pytest.mark.slow  # a Ray instance's start-up and its workers' imports: about a minute here
def test_compare_on_ray_gives_the_local_numbers(compared, tmp_path, monkeypatch):
    """--executor ray (a local instance started by the command) runs the same evaluations as Ray tasks and ends
    with the local run's comparison."""
    pytest.importorskip("ray")
    tmp, _ = compared
    monkeypatch.setenv("RAY_worker_niceness", "0")
    r = _compare(tmp_path, "ray", "--executor", "ray", "--workers", "2")
    assert r.returncode == 0, r.stderr[-3000:] + r.stdout[-3000:]
    a = json.loads((tmp / "a" / "comparison.json").read_text())["policies"]
    b = json.loads((tmp_path / "ray" / "comparison.json").read_text())["policies"]
    assert a == b
