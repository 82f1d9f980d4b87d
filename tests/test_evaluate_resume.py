"""Interrupted evaluations: SIGTERM / SIGINT leave a partial evaluation marked partial and a resume point;
`--resume DIR` continues from the last resume point and ends byte-identical to the uninterrupted run, however
often and wherever the run was killed (real `softtrack evaluate` processes, the real teacher, residual and
planner, the surrogate soil and Newton MPM)."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

EVALUATE = [sys.executable, "-m", "softtrack.cli", "evaluate"]
RESULT_FILES = ("evaluation.json", "episodes.jsonl", "placements.jsonl")


def _args(out: Path, *extra: str) -> list[str]:
    return [*EVALUATE, "--soil", "surrogate", "--families", "ground", "mud", "--clips", "dev:dev0_5s", "--seed", "24",
            *extra, "--out", str(out)]


def _run(argv, timeout=600):
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout)


def _interrupt(argv, run_dir: Path, sig: int, delay_s: float) -> subprocess.CompletedProcess:
    """Start the command, wait for its first resume point, then send ``sig`` after ``delay_s``."""
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while not (run_dir / "resume.json").is_file():
        assert p.poll() is None, p.communicate()
        assert time.time() - t0 < 300
        time.sleep(0.02)
    time.sleep(delay_s)
    p.send_signal(sig)
    out, err = p.communicate(timeout=300)
    return subprocess.CompletedProcess(argv, p.returncode, out, err)


def _point(d: Path) -> bytes:
    """The run's resume point record now (b"" once a finished run has removed it)."""
    try:
        return (d / "resume.json").read_bytes()
    except FileNotFoundError:
        return b""


def _same_results(a: Path, b: Path, drop=()) -> None:
    for name in RESULT_FILES:
        if name == "evaluation.json" and drop:
            ja, jb = (json.loads((d / name).read_text()) for d in (a, b))
            for k in drop:
                for part in ("planner", "mpc"):
                    ja.get(part, {}).pop(k, None), jb.get(part, {}).pop(k, None)
            assert ja == jb
        else:
            assert (a / name).read_bytes() == (b / name).read_bytes(), name


def test_killed_anywhere_and_resumed_it_ends_byte_identical(tmp_path):
    """First a SIGTERM (a partial evaluation, marked partial; exit status 143), then SIGKILLs at random points
    (no handler runs: the last periodic resume point counts), each followed by --resume, until it finishes. Each
    kill comes at a random moment after the resumed run wrote a resume point of its own (a fixed delay let an
    unloaded machine finish before the first kill)."""
    full = tmp_path / "full"
    r = _run(_args(full, "--duration", "6"))
    assert r.returncode == 0, r.stderr
    d = tmp_path / "int"
    argv = _args(d, "--duration", "6", "--checkpoint-every-s", "0.1")
    r = _interrupt(argv, d, signal.SIGTERM, 0.3)
    assert r.returncode == 128 + signal.SIGTERM, r.stderr
    assert "interrupted by SIGTERM" in r.stderr and f"--resume {d}" in r.stderr
    part = json.loads((d / "evaluation.json").read_text())["partial"]
    assert part["signal"] == "SIGTERM" and 0 < part["steps_done"] < part["steps"]
    assert json.loads((d / "receipt.json").read_text())["exit_status"] == "interrupted"
    rng = random.Random(7)
    kills = 0
    for _ in range(6):
        resumed = [*EVALUATE, "--resume", str(d), "--checkpoint-every-s", "0.1"]
        if kills < 3:
            before = _point(d)
            p = subprocess.Popen(resumed, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            t0 = time.time()  # killed once it has written a resume point of its own, at a random moment after that
            while p.poll() is None and _point(d) == before and time.time() - t0 < 300:
                time.sleep(0.01)
            time.sleep(rng.uniform(0.0, 0.3))
            if p.poll() is None:
                p.send_signal(signal.SIGKILL)
                kills += 1
            p.communicate(timeout=300)
            if (d / "receipt.json").is_file() and json.loads((d / "receipt.json").read_text())["exit_status"] == "ok":
                break
            continue
        r = _run(resumed)
        assert r.returncode == 0, r.stderr
        break
    assert json.loads((d / "receipt.json").read_text())["exit_status"] == "ok"
    assert kills >= 1
    _same_results(full, d)
    assert not (d / "resume.pkl").exists()  # finished: nothing left to continue


@pytest.mark.parametrize("policy", ["soil-residual-v2", "planner", "mpc",
                                    pytest.param("mpc-bank", marks=pytest.mark.slow)])
def test_a_policy_with_state_resumes_exactly(tmp_path, policy):
    """The residual's observation history, the planner's warm-started plan and the MPC's state (its estimate's
    streams, drift and height counter; its model soil's heightfield, identified scales, covariance and load-sensor
    streams) are part of the resume point. Mutations tried for the MPC (each fails the comparison): the model's
    theta/P left out of the snapshot; the estimate's drift not restored; the load sensors' streams not restored."""
    extra = ["--policy", policy, "--duration", "2"]
    if policy == "mpc-bank":  # the bank's forms: their followers, scales, posterior and the view the trials load
        extra = ["--policy", "mpc", "--mpc.identify", "bank", "--duration", "2"]
    if policy in ("planner", "mpc", "mpc-bank"):
        extra += ["--planner.samples", "4", "--planner.horizon", "6"]
    full, d = tmp_path / "full", tmp_path / "int"
    r = _run(_args(full, *extra))
    assert r.returncode == 0, r.stderr
    # the signal right after the first resume point: on an idle machine the 2 s residual run ends within 0.2 s of it
    r = _interrupt(_args(d, *extra, "--checkpoint-every-s", "0.05"), d, signal.SIGINT, 0.0)
    assert r.returncode == 128 + signal.SIGINT, r.stderr
    r = _run([*EVALUATE, "--resume", str(d)])
    assert r.returncode == 0, r.stderr
    assert json.loads((d / "receipt.json").read_text())["resumed_from_step"] > 0
    _same_results(full, d, drop=("planning_s_per_step", "planning_wall_s"))  # this machine's wall time


@pytest.mark.long
def test_an_mpm_evaluation_resumes_exactly(tmp_path):
    """Newton MPM soil (the CPU's fixed grid): the particles and the implicit solver's warm starts are in the resume
    point, so an MPM run interrupted and resumed ends byte-identical too (tests/test_soil_mpm.py has the mutation:
    the warm starts left out)."""
    mpm = [*EVALUATE, "--soil", "mpm", "--voxel", "0.08", "--depth", "0.06", "--families", "mud", "--clips",
           "dev:dev0_5s", "--seed", "24", "--duration", "0.6"]
    full, d = tmp_path / "full", tmp_path / "int"
    r = _run([*mpm, "--out", str(full)])
    assert r.returncode == 0, r.stderr
    r = _interrupt([*mpm, "--checkpoint-every-s", "0.05", "--out", str(d)], d, signal.SIGINT, 0.0)
    assert r.returncode == 128 + signal.SIGINT, r.stderr
    assert json.loads((d / "evaluation.json").read_text())["partial"]["resume"] is not None
    r = _run([*EVALUATE, "--resume", str(d)])
    assert r.returncode == 0, r.stderr
    assert json.loads((d / "receipt.json").read_text())["resumed_from_step"] > 0
    _same_results(full, d)


def test_a_run_that_cannot_snapshot_keeps_a_partial_evaluation(tmp_path):
    """A recording run has no resume point (its recorder's buffers are not in one): SIGTERM still leaves the
    episodes so far, marked partial, and says why there is no resume point."""
    d = tmp_path / "rec"
    argv = [*_args(d, "--duration", "4", "--checkpoint-every-s", "0.05", "--record")]
    log = tmp_path / "err.txt"
    with open(log, "w") as f:
        p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=f, text=True)
        t0 = time.time()
        while "no resume points" not in log.read_text():  # its first resume point was refused: it is stepping
            assert p.poll() is None and time.time() - t0 < 300, log.read_text()
            time.sleep(0.05)
        p.send_signal(signal.SIGTERM)
        p.wait(timeout=300)
    err = log.read_text()
    assert p.returncode == 128 + signal.SIGTERM, err
    part = json.loads((d / "evaluation.json").read_text())["partial"]
    assert part["resume"] is None and "recording" in part["why_no_resume"]
    assert "cannot be resumed" in err and not (d / "resume.pkl").exists()


def test_resume_refuses_a_changed_setting_and_a_tampered_point(tmp_path):
    d = tmp_path / "int"
    r = _interrupt(_args(d, "--duration", "6", "--checkpoint-every-s", "0.1"), d, signal.SIGTERM, 0.2)
    assert r.returncode == 128 + signal.SIGTERM
    r = _run([*EVALUATE, "--resume", str(d), "--seed", "25"])
    assert r.returncode == 2 and "--seed differs from the interrupted run's (24)" in r.stderr, r.stderr
    data = (d / "resume.pkl").read_bytes()
    (d / "resume.pkl").write_bytes(data[: len(data) // 2])
    r = _run([*EVALUATE, "--resume", str(d)])
    assert r.returncode == 2 and "does not match the SHA256" in r.stderr, r.stderr
    assert os.path.getsize(d / "resume.pkl") == len(data) // 2  # nothing rewritten
