"""Shared fixtures: the real assets (fetched by `make test` before pytest runs)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from softtrack import assets


@pytest.fixture(scope="session")
def teacher():
    from softtrack.teacher import OnnxTeacher

    return OnnxTeacher()


@pytest.fixture(scope="session")
def g1_model():
    from softtrack.host.scene import build_model

    return build_model()


@pytest.fixture(scope="session")
def embedded_clip():
    from softtrack.motion.extract import load_embedded_clip

    return load_embedded_clip()


@pytest.fixture(scope="session")
def holosoma_clip_path():
    return assets.asset_path(assets.CLIP_LARGEBOX)


def save_npz(path, **arrays):
    np.savez(path, **arrays)
    return path


# The smallest study plan that still runs every step (smoke test, admission, both arms, evaluations,
# gates) on surrogate soil: shared by the study tests and the demo test. The cpu profile: its critic's
# checkpoints are 4 MB where the report profile's are 46 MB, written and hashed three times per phase.
MINI = """
name = "mini"
soil = "surrogate"
voxel = 0.08
original_depth = 0.14
envs = 2
rollouts_per_phase = 1
phase_seeds = [23]
train_families = ["ground", "sand"]
[train]
profile = "cpu"
[arms.scheduled]
depths = ["admitted"]
[arms.direct]
depths = [0.14]
[smoke]
phases = 2
rollouts_per_phase = 1
[evaluation]
seed = 23
paired_seed = 41
families = ["ground", "sand"]
clips = ["dev"]
duration_s = 1.0
[admission]
candidates = [0.02]
if_none_admitted = "use_last_candidate"
soil_failure_reduction = 0.50
ground_failures_max = 0
exposure_fraction = 0.25
full_references_with_contact_min = 1
[gates]
soil_failure_reduction = 0.20
ground_failures_max = 0
rmse_regression_tolerance = 0.0
exposure_fraction = 0.25
full_references_with_contact_min = 1
curriculum_failure_reduction = 0.20
[options]
full_reference_mixture = 0.0
competence_progression = false
"""


def study_process(plan: Path, out: Path, args: tuple[str, ...] = (), **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "softtrack.cli", "study", "--plan", str(plan), "--out", str(out),
                             *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kw)


# Expensive shared fixtures: under pytest-xdist (`make test` runs two workers with --dist loadgroup) every
# test that uses one of them runs on the same worker, so the fixture is built once, not once per worker.
SHARED_FIXTURES = ("mini_study", "small_study", "recorded", "two_boxes", "trainer", "small_run")


def pytest_collection_modifyitems(config, items):
    unit = {}  # the unit xdist hands a worker: a shared fixture's group, or the test alone
    for item in items:
        unit[item.nodeid] = item.nodeid
        for name in SHARED_FIXTURES:
            if name in getattr(item, "fixturenames", ()):
                item.add_marker(pytest.mark.xdist_group(name))
                unit[item.nodeid] = name
                break
    # units holding a test marked long start first (a stable sort): the short ones fill in behind them,
    # so both workers run out of work at about the same time instead of one finishing a long test alone
    long = {unit[i.nodeid] for i in items if i.get_closest_marker("long")}
    items.sort(key=lambda i: unit[i.nodeid] not in long)


@pytest.fixture(scope="session")
def mini_study(tmp_path_factory):
    """The mini plan run to its end once by the local executor: (plan file, study directory, its output).
    The directory is ROOT/demo/study, where `softtrack demo --out ROOT/demo --study-plan PLAN` finds the
    finished study and reuses it; the study tests only read it."""
    root = tmp_path_factory.mktemp("mini")
    plan = root / "mini.toml"
    plan.write_text(MINI)
    out = root / "demo" / "study"
    proc = study_process(plan, out)
    text, _ = proc.communicate(timeout=900)
    assert proc.returncode == 0, text[-3000:]
    return plan, out, text


def run_main(capsys, *args: str) -> tuple[int, str, str]:
    """`softtrack ARGS` through the command line's own main in this process (the imports of the test
    process are reused): (exit status, stdout, stderr). Parse errors leave through SystemExit, as on the
    command line."""
    from softtrack.cli import main

    try:
        code = main(list(args))
    except SystemExit as e:
        code = e.code
    got = capsys.readouterr()
    return code, got.out, got.err


def small_runner(teacher, backend: str, family: str):
    """A real evaluation loop on the first dev clip, one environment, observation noise off (so a planner's
    trials and the real steps see the same inputs); the teacher acts until a test sets ``runner.policy``."""
    from softtrack.env.reference import EnvTask
    from softtrack.eval.policies import TeacherPolicy
    from softtrack.eval.rollout import TrackingRunner
    from softtrack.motion.library import window_set
    from softtrack.soil.config import SoilConfig
    from softtrack.soil.setup import build_world
    from softtrack.terrain.map import build_map
    from softtrack.terrain.placement import PlacementConfig, Placer

    tasks = [EnvTask(family, window_set("dev")[0])]
    placer = Placer(build_map(0), PlacementConfig(), seed=23)
    host, coupling = build_world(SoilConfig(backend=backend), [family], placer, drive=teacher.drive)
    return TrackingRunner(tasks, TeacherPolicy(teacher), seed=23, host=host, placer=placer, coupling=coupling,
                          obs_noise=None)
