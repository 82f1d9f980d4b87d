"""`--device` on the probes, the soil convergence study, calibrate and `make bench` (issue 16, item 1):
given explicitly as cpu it gives the same numbers as the default, is recorded in config.json and the
receipt, and a device this machine lacks is refused before anything is written."""

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from softtrack.probes.calibrate import CalibrateConfig, run_calibrate
from softtrack.probes.fidelity import FidelityConfig, case_configs
from softtrack.probes.force_depth import ForceDepthConfig, case_settings, run_force_depth
from softtrack.soil.config import SoilConfigError
from softtrack.soil.mpm import cpu_profile

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.long
def test_force_depth_probe_with_an_explicit_cpu_device_equals_the_default(tmp_path):
    base = ForceDepthConfig(materials=("sand",), depths=(0.06,), speeds_mps=(0.2,), mpm=cpu_profile(0.08),
                           drag_depths_fraction=(),
                            out=tmp_path / "default")
    a = run_force_depth(base)
    b = run_force_depth(replace(base, device="cpu", out=tmp_path / "explicit"))
    strip = lambda r: [{**c, "vertical": [{k: v for k, v in x.items() if k not in ("ms_per_tick", "wall_s")}  # noqa: E731
                                          for x in c["vertical"]]} for c in r["cases"]]
    assert strip(a) == strip(b)
    assert json.loads((tmp_path / "explicit" / "config.json").read_text())["device"] == "cpu"
    assert json.loads((tmp_path / "explicit" / "receipt.json").read_text())["devices"] == {"soil": "cpu"}


def test_a_gpu_case_never_reuses_a_cpu_case_and_cpu_keys_are_unchanged():
    cpu = ForceDepthConfig(materials=("sand",), depths=(0.14,))
    assert case_settings(cpu, "sand", 0.14)["device"] == "cpu"  # the key every shipped curve has
    assert case_settings(replace(cpu, device="cuda:0"), "sand", 0.14) != case_settings(cpu, "sand", 0.14)
    (fd, _, _), *_ = case_configs(FidelityConfig(materials=("sand",), voxels=(0.08,), device="cuda"))
    assert fd.device == "cuda"


def test_a_missing_cuda_device_is_refused_before_any_run_directory(tmp_path):
    with pytest.raises(SoilConfigError, match="cuda:7"):
        run_force_depth(ForceDepthConfig(device="cuda:7", out=tmp_path / "fd"))
    with pytest.raises(SoilConfigError, match="cuda:7"):
        run_calibrate(CalibrateConfig(device="cuda:7", out=tmp_path / "cal"), progress=lambda *a: None)
    assert not (tmp_path / "fd").exists() and not (tmp_path / "cal").exists()
    import contextlib
    import io

    from softtrack.cli import main

    for cmd in (["probe", "guided-foot"], ["fidelity"], ["calibrate"]):
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf), pytest.raises(SystemExit):
            main([*cmd, "--help"])
        assert "--device" in buf.getvalue(), cmd


def test_make_bench_takes_a_device_and_refuses_a_missing_one():
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "run_all.py"), "--device", "cuda:7"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "cuda:7" in r.stderr
    assert "DEVICE" in (ROOT / "Makefile").read_text()


def test_graph_capture_is_off_on_the_cpu_and_refused_when_asked_for():
    from softtrack.errors import InputError
    from softtrack.soil.config import SoilConfig
    from softtrack.soil.mpm import MPMConfig, graph_capture

    for grid in ("fixed", "sparse"):
        assert graph_capture(MPMConfig(grid_type=grid), "cpu")[0] is False
    assert graph_capture(MPMConfig(graph="off"), "cuda:0") == (False, "graph capture off (--mpm.graph off)")
    with pytest.raises(InputError, match="CUDA device"):
        graph_capture(MPMConfig(graph="on"), "cpu")
    with pytest.raises(InputError, match="--mpm.graph on"):
        SoilConfig(backend="mpm", mpm=MPMConfig(graph="on")).check()
    # a new setting at its default leaves every cached case key as it was
    base = ForceDepthConfig(materials=("sand",), depths=(0.14,))
    assert "graph" not in case_settings(base, "sand", 0.14)["mpm"]
    assert case_settings(replace(base, mpm=replace(base.mpm, graph="on")), "sand", 0.14)["mpm"]["graph"] == "on"


def test_cpu_mpm_soil_steps_uncaptured_with_its_notes_as_before():
    import numpy as np

    from softtrack.soil.backend import WorldSpec
    from softtrack.soil.mpm import MPMSoil, cpu_profile
    from softtrack.terrain.geometry import bed_for_depth
    from softtrack.terrain.map import build_map

    tile = build_map(0).tiles_of("sand")[0]
    from softtrack.probes.guided import left_foot_shapes
    from softtrack.soil.backend import ColliderBody

    shapes, _ = left_foot_shapes()
    soil = MPMSoil([WorldSpec(origin_xy=tile.origin, strips=tile.strips, rocks=tile.rocks, bed=bed_for_depth(0.06))],
                   [ColliderBody("foot", shapes, 1.0, (0, 0, 0), (1.0, 1.0, 1.0), (1, 0, 0, 0))], cpu_profile(0.08))
    assert soil.graph is False and soil.describe()["graph_capture"] is False
    assert not any("graph" in n for n in soil.config_notes)
    assert soil._captured is None and np.isfinite(soil.initial_q).all()
