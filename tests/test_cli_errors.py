"""Bad input on every subcommand: exit status 2, one line naming the problem and the fix, no
traceback, and no run directory created or changed (issue: conformance and reliability)."""

import dataclasses
import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from softtrack import cli


def tree(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(root.rglob("*"))}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("inputs")
    good = {"format": "softtrack-residual-v1", "residual": {}, "critic": {}, "rollout": 0, "teacher_sha256": "x"}
    torch.save(good, d / "whole.pt")
    data = (d / "whole.pt").read_bytes()
    (d / "truncated.pt").write_bytes(data[: len(data) // 2])
    torch.save({"format": "something else"}, d / "foreign.pt")
    (d / "notes.json").write_text(json.dumps({"hello": 1}))
    (d / "garbage.npz").write_bytes(b"\x00not an npz at all")
    (d / "bad.toml").write_text("name = [unclosed")
    (d / "bad.xml").write_text("<testsuite")
    (d / "empty_dir").mkdir()
    resume = d / "tampered_run"
    resume.mkdir()
    (resume / "resume.pt").write_bytes(b"whatever")
    (resume / "resume.json").write_text(json.dumps({"format": "softtrack-resume-v1", "sha256": "0" * 64}))
    finished = d / "finished"
    finished.mkdir()
    (finished / "receipt.json").write_text(json.dumps({"exit_status": "ok"}))
    (finished / "evaluation.json").write_text("{}")
    return d


# (argv, a fragment the one line must contain); {d} is the folder of prepared bad files
CASES = [
    # evaluate: every option kind
    ("evaluate --seed -5", "--seed -5 is negative"),
    ("evaluate --seed abc", "--seed"),
    ("evaluate --duration 0", "--duration must be positive"),
    ("evaluate --duration nan", "--duration is NaN"),
    ("evaluate --duration inf", "--duration is infinite"),
    ("evaluate --host-threads 0", "--host-threads must be positive"),
    ("evaluate --voxel -0.02", "--voxel -0.02 is negative"),
    ("evaluate --mpm.voxel 0.04", "mpm.voxel"),
    ("evaluate --depth 0.5", "depth"),
    ("evaluate --soil lava", "--soil"),
    ("evaluate --policy mpc --mpc.prior nosuch", "unknown surrogate preset"),
    ("evaluate --policy planner --planner.model-preset nosuch", "unknown surrogate preset"),
    ("evaluate --policy mpc --mpc.robust-models 0", "--mpc.robust-models must be a positive integer"),
    ("evaluate --policy mpc --mpc.scale-min 2", "--mpc.scale-min must be below 1"),
    ("evaluate --families lava", "invalid choice 'lava'"),
    ("evaluate --clips {d}/missing.npz", "missing.npz"),
    ("evaluate --clips {d}/garbage.npz", "garbage.npz"),
    ("evaluate --policy {d}/missing.pt", "missing.pt"),
    ("evaluate --policy {d}/truncated.pt", "truncated"),
    ("evaluate --policy {d}/foreign.pt", "not a softtrack residual checkpoint"),
    ("evaluate --policy {d}/notes.json", "notes.json"),
    ("evaluate --soil surrogate --families sand --surrogate.preset nosuch", "unknown surrogate preset"),
    ("evaluate --soil surrogate --families sand --surrogate.preset {d}/notes.json", "not a preset file"),
    ("evaluate --terminations.anchor-ori-threshold-rad -1", "negative"),
    ("evaluate --placement.random-proposals 0", "must be positive"),
    ("evaluate --host mjwarp --soil surrogate --families sand", "--host mjwarp runs flat rigid ground only"),
    ("evaluate --soil mpm --families sand --mpm.graph on", "--mpm.graph on: graph capture needs a CUDA device"),
    ("train --envs 3 --env.streams twins", "--envs 3 is odd"),
    ("train --ppo.antithetic", "add --env.streams twins"),
    ("evaluate --out {d}/finished", "already holds a finished run; use --force"),
    ("evaluate --resume {d}/empty_dir", "no resume.pkl there"),
    ("evaluate --resume {d}/tampered_run", "no resume.pkl there"),
    ("evaluate --checkpoint-every-s -1", "negative"),
    # train
    ("train --rollouts 0", "--rollouts must be positive"),
    ("train --envs 100", "tiles"),
    ("train --init {d}/truncated.pt", "truncated"),
    ("train --init {d}/missing.pt", "no such file"),
    ("train --init {d}/notes.json", "cannot be read as a checkpoint"),
    ("train --resume {d}/empty_dir", "no resume.pt"),
    ("train --resume {d}/tampered_run", "does not match the SHA256"),
    ("train --ppo.gamma 1.5", "fraction"),
    ("train --teacher-ankle-offset nan", "NaN"),
    ("train --env.host-threads 0", "--env.host-threads must be positive"),
    ("train --out {d}/finished", "already holds a finished run"),
    # compare
    ("compare soil-residual-v2 --seeds 24-", "--seeds '24-'"),
    ("compare soil-residual-v2 --seeds 26-24", "--seeds '26-24'"),
    ("compare soil-residual-v2 --seeds 24,24", "names a seed twice"),
    ("compare nosuch", "unknown policy 'nosuch'"),
    ("compare teacher", "nothing to compare"),
    ("compare soil-residual-v2 --workers 0", "--workers must be a positive integer"),
    ("compare soil-residual-v2 --duration 0", "--duration must be positive"),
    ("compare soil-residual-v2 --soil rigid", "--soil rigid with soil families"),
    ("compare soil-residual-v2 --out {d}/finished", "holds another command's run"),
    # study and report
    ("study --plan nosuch", "neither a built-in plan"),
    ("study --plan {d}/bad.toml", "bad.toml"),
    ("study --tests-result {d}/bad.xml", "not a readable JUnit XML file"),
    ("study --soil lava", "--soil"),
    ("report --dir {d}/empty_dir", "not a finished study folder"),
    ("report --dir {d}/missing", "not a finished study folder"),
    # calibrate and probes
    ("calibrate --voxel 0", "--voxel must be positive"),
    ("calibrate --materials lava", "lava"),
    ("calibrate --validate {d}/missing.json", "no such preset file"),
    ("calibrate --validate {d}/notes.json", "not a preset file"),
    ("calibrate --reuse-curves {d}/missing", "no such folder"),
    ("probe guided-foot --cycles 0", "--cycles must be positive"),
    ("probe guided-foot --depths 0.5", "depth"),
    ("probe guided-foot --out {d}/finished", "already holds a finished run"),
    ("probe force-depth --sole lava", "--sole"),
    ("probe force-depth --speeds-mps -1", "negative"),
    ("probe effective-mass --samples-per-clip 0", "must be positive"),
    ("probe effective-mass --clips lava", "lava"),
    # terrain, assets, demo
    ("terrain --family lava", "invalid choice 'lava'"),
    ("terrain --voxel nan", "NaN"),
    ("terrain --depth 0", "must be positive"),
    ("assets --bogus", "--bogus"),
    ("demo --duration -1", "negative"),
]


@pytest.mark.parametrize("argv,fragment", CASES, ids=[c[0].replace("{d}/", "") for c in CASES])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(argv, fragment, files, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # default --out folders would appear here
    before_inputs, before_here = tree(files), tree(tmp_path)
    args = [a.replace("{d}", str(files)) for a in argv.split()]
    try:
        rc = cli.main(args)
    except SystemExit as e:
        rc = e.code
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, err
    assert len(lines) == 1 and lines[0].startswith("softtrack: error:"), err
    assert fragment.replace("{d}/", "") in lines[0], lines[0]
    assert "Traceback" not in err
    assert tree(tmp_path) == before_here, "a run directory was created"
    assert tree(files) == before_inputs, "an input or a finished run was changed"


def test_a_real_process_prints_one_line_and_no_traceback(tmp_path):
    """The same through the installed entry point (a fresh interpreter, as a user runs it)."""
    r = subprocess.run([sys.executable, "-m", "softtrack.cli", "evaluate", "--seed", "-5", "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert [ln for ln in r.stderr.splitlines() if ln.strip()] == ["softtrack: error: --seed -5 is negative; give a value >= 0"]
    assert not (tmp_path / "o").exists()


def test_force_replaces_a_finished_run_and_removes_its_stale_files(tmp_path):
    from softtrack.errors import InputError
    from softtrack.provenance import RunDir

    run = RunDir(tmp_path / "r", "x", {"a": 1})
    (run.path / "stale.json").write_text("{}")
    (run.path / "checkpoints").mkdir()
    (run.path / "nested_run").mkdir()
    run.finish("ok")
    with pytest.raises(InputError, match="--force"):
        RunDir(tmp_path / "r", "x", {"a": 1})

    @dataclasses.dataclass
    class Forced:
        force: bool = True

    RunDir(tmp_path / "r", "x", Forced())
    left = {p.name for p in (tmp_path / "r").iterdir()}
    assert "stale.json" not in left and "checkpoints" not in left and "nested_run" in left
    assert json.loads((tmp_path / "r" / "config.json").read_text()) == {"force": True}
