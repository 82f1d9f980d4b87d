"""A run killed (SIGKILL) at any moment leaves, for every file that exists under its real name, a
whole file: the previous complete one or the new complete one, never a torn one. Real processes
killed at random points (seeded), then every file is parsed."""

import contextlib
import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

CLI = [sys.executable, "-m", "softtrack.cli"]


def check_every_file(root):
    checked = 0
    for p in root.rglob("*"):
        if not p.is_file() or p.name.endswith(".part") or p.parent.name == "tb":
            continue  # a temporary name is not the file; TensorBoard event files are append-only streams
        if p.suffix == ".json":
            json.loads(p.read_text())
        elif p.suffix == ".jsonl":
            for line in p.read_text().splitlines():
                json.loads(line)
        elif p.suffix == ".pt":
            torch.load(p, map_location="cpu", weights_only=p.name != "resume.pt")
        elif p.suffix == ".npz":
            with np.load(p, allow_pickle=False) as z:
                [z[k] for k in z.files]
        elif p.suffix == ".html":
            assert p.read_text().rstrip().endswith("</html>"), p
        checked += 1
    return checked


def kill_at(argv, delay, cwd, after=None):
    """Start the process and SIGKILL it ``delay`` seconds later; with ``after`` (a path), the delay counts
    from the moment that file first exists (a loaded machine starts Python slower than a delay can say)."""
    proc = subprocess.Popen(argv, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.monotonic()
    while after is not None and not after.exists():
        assert proc.poll() is None and time.monotonic() - t0 < 120, f"{after} never appeared"
        time.sleep(0.01)
    time.sleep(delay)
    proc.send_signal(signal.SIGKILL)
    proc.wait()


@pytest.mark.parametrize("k", range(4))
def test_training_killed_at_random_points_leaves_whole_files(tmp_path, k):
    delay = np.random.default_rng(100 + k).uniform(4.0, 12.0)  # import + start-up, then rollouts and checkpoints
    out = tmp_path / "train"
    kill_at(CLI + ["train", "--soil", "rigid", "--rollouts", "40", "--envs", "2", "--checkpoint-every", "1",
                   "--env.families", "ground", "--env.clips", "dev", "--out", str(out)], delay, tmp_path)
    n = check_every_file(tmp_path)
    assert n >= 1 or not out.exists()


@pytest.mark.long
def test_evaluation_killed_at_random_points_leaves_whole_files(tmp_path):
    rng = np.random.default_rng(7)
    for i in range(3):
        out = tmp_path / f"eval{i}"
        kill_at(CLI + ["evaluate", "--duration", "4", "--out", str(out)], rng.uniform(2.0, 7.0), tmp_path)
        check_every_file(tmp_path)


def test_a_page_rewritten_while_killed_is_old_or_new(tmp_path):
    """report.html is written by atomic_write_text: a process rewriting a large page in a loop, killed at
    random points, leaves a whole page each time."""
    target = tmp_path / "report.html"
    code = ("import sys, itertools\nfrom softtrack.provenance import atomic_write_text\n"
            "for i in itertools.count():\n"
            "    atomic_write_text(sys.argv[1], '<html>' + ('x%d ' % i) * 400000 + '</html>')\n")
    rng = np.random.default_rng(11)
    for _ in range(5):
        kill_at([sys.executable, "-c", code, str(target)], rng.uniform(0.0, 1.2), tmp_path, after=target)
        assert check_every_file(tmp_path) == 1


def test_atomic_files_get_the_umask_mode_like_a_plain_write(tmp_path):
    """A file written atomically is as readable as one written with open(): mkstemp's 0600 would hide config.json,
    evaluation.json and the pages from a colleague or a web server."""
    import os

    from softtrack.provenance import write_json

    old = os.umask(0o022)
    try:
        write_json(tmp_path / "a.json", {"x": 1})
        (tmp_path / "b.json").write_text("{}")
        os.umask(0o077)
        write_json(tmp_path / "c.json", {"x": 1})
    finally:
        os.umask(old)
    mode = lambda p: (tmp_path / p).stat().st_mode & 0o777  # noqa: E731
    assert mode("a.json") == mode("b.json") == 0o644
    assert mode("c.json") == 0o600


@pytest.mark.parametrize("dies_after", [0, 1, 2])
def test_a_resume_point_and_its_record_verify_wherever_a_kill_falls(tmp_path, monkeypatch, dies_after):
    """A resume point is two files (resume.pkl, resume.json with its SHA256); a kill after any number of the second
    save's writes leaves a pair that loads, the old point or the new one. The old order (file first, record second)
    fails at dies_after=1: a new file that the old record refuses (seen once as a flaky kill-anywhere test)."""
    from softtrack import provenance
    from softtrack.eval import resume

    snap = lambda step: {"steps_done": step}  # noqa: E731
    resume.save(tmp_path, None, snap(10), [])
    real, writes = provenance.atomic_write_bytes, []

    def dying_write(path, data):
        if len(writes) == dies_after:
            raise KeyboardInterrupt  # as a SIGKILL would: nothing after this write happens
        writes.append(path)
        real(path, data)

    monkeypatch.setattr(provenance, "atomic_write_bytes", dying_write)
    with pytest.raises(KeyboardInterrupt) if dies_after < 2 else contextlib.nullcontext():
        resume.save(tmp_path, None, snap(20), [])
    monkeypatch.setattr(provenance, "atomic_write_bytes", real)
    loaded = resume.load(tmp_path)["runner"]["steps_done"]
    assert loaded == (20 if dies_after == 2 else 10)


def test_a_file_its_record_did_not_vouch_for_is_not_vouched_for_by_the_next(tmp_path, monkeypatch):
    """A changed resume.pkl, then a save killed between its record and its file: the new record names only the new
    file, not the changed one it found there, so --resume refuses (it used to hash whatever file was there)."""
    from softtrack import provenance
    from softtrack.eval import resume

    resume.save(tmp_path, None, {"steps_done": 10}, [])
    (tmp_path / "resume.pkl").write_bytes(b"not the point that was written")
    real = provenance.atomic_write_bytes
    calls = []

    def dying_write(path, data):
        if calls:
            raise KeyboardInterrupt
        calls.append(path)
        real(path, data)

    monkeypatch.setattr(provenance, "atomic_write_bytes", dying_write)
    with pytest.raises(KeyboardInterrupt):
        resume.save(tmp_path, None, {"steps_done": 20}, [])
    monkeypatch.setattr(provenance, "atomic_write_bytes", real)
    with pytest.raises(resume.ResumeInputError, match="does not match the SHA256"):
        resume.load(tmp_path)
