"""Random streams follow the episode, not the environment's index: every stream of an evaluation is the
environment's own (observation corruption, placement, reset noise and the planner's candidates from (seed, family,
clip, episode); the MPC's state-estimate and load-sensor noise from (seed, family, clip), one stream over the robot's
episodes), so one family run alone, in the four-family panel or in the panel in another order gives the same
episodes (real `softtrack evaluate` runs: the ONNX teacher, the shipped residual, the MPC, the surrogate soil)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

EVALUATE = [sys.executable, "-m", "softtrack.cli", "evaluate", "--soil", "surrogate", "--seed", "24"]


def _family(tmp_path, name, families, *extra):
    out = tmp_path / name
    r = subprocess.run([*EVALUATE, "--families", *families, *extra, "--out", str(out)], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    fam = json.loads((out / "evaluation.json").read_text())["families"]["mud"]
    eps = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    return fam, sorted((e["clip"], e["episode"], json.dumps(e, sort_keys=True)) for e in eps if e["family"] == "mud")


MPC_SMALL = ("--planner.samples", "3", "--planner.horizon", "4", "--planner.interval", "4")


@pytest.mark.parametrize("policy, panels, extra", [
    ("teacher", [("mud",), ("ground", "sand", "mud", "mixed_rocks"), ("mixed_rocks", "mud", "sand", "ground")], ()),
    ("soil-residual-v2", [("mud",), ("sand", "mud")], ()),
    ("mpc", [("mud",), ("sand", "mud")], MPC_SMALL),  # its estimate's and its load sensors' noise too
])
def test_a_family_gives_the_same_episodes_whatever_runs_beside_it(tmp_path, policy, panels, extra):
    got = [_family(tmp_path, f"p{i}", fams, "--policy", policy, "--duration", "3", *extra)
           for i, fams in enumerate(panels)]
    first_fam, first_eps = got[0]
    assert first_fam["task_failures"] > 0 and first_eps  # the teacher fails on mud: the streams matter
    for fam, eps in got[1:]:
        assert eps == first_eps
        assert fam == first_fam  # failures, RMSEs, placement, action accounting


@pytest.mark.slow
def test_an_mpm_world_solved_on_its_own_is_the_same_whatever_runs_beside_it(tmp_path):
    """Newton MPM with --mpm.solve per-world: sand alone and sand beside mud give the same family summary to the
    last digit (with the default joint solve the sand's root RMSE moved from 0.0951 to 0.0916 m over 1 s here: the
    shared tolerance). About 2 minutes on this CPU, so a slow check."""
    mpm = ("--soil", "mpm", "--voxel", "0.08", "--depth", "0.06", "--clips", "dev:dev0_5s", "--duration", "1",
           "--mpm.solve", "per-world")
    got = []
    for name, families in (("alone", ("sand",)), ("beside", ("mud", "sand"))):
        out = tmp_path / name
        r = subprocess.run([*EVALUATE[:4], "--seed", "24", "--families", *families, *mpm, "--out", str(out)],
                           capture_output=True, text=True, timeout=1200)
        assert r.returncode == 0, r.stderr[-3000:]
        got.append(json.loads((out / "evaluation.json").read_text())["families"]["sand"])
    assert got[0] == got[1] and got[0]["robot_seconds"] > 0
