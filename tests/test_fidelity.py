"""The soil convergence study's pipeline at coarse voxels: cases computed once, cached by their
settings hash, reused on a rerun; shipped reference curves count as cached; the voxel-to-voxel
change in the table is computed from the cases' own forces."""

import json
import subprocess
import sys

import pytest

from softtrack.probes.fidelity import FidelityConfig, run_fidelity


def test_small_study_caches_its_cases_and_reports_the_change_between_voxels(tmp_path):
    cfg = FidelityConfig(materials=("sand",), depths=(0.06,), soles=("plate",), voxels=(0.08, 0.06), drag=False,
                         out=tmp_path / "fid")
    first = run_fidelity(cfg, progress=False)
    assert [c["source"] for c in first["cases"]] == ["computed", "computed"]
    assert len(list((tmp_path / "fid" / "cases").glob("*.json"))) == 2
    assert (tmp_path / "fid" / "force_depth.png").is_file()
    coarse, fine = first["cases"]
    (series,) = first["series"]
    (step,) = series["steps"]
    assert (step["from_voxel_m"], step["to_voxel_m"]) == (0.08, 0.06)
    assert fine["force_n_at"]["6cm"] is None and step["relative_change"]["6cm"] is None  # a 6 cm bed stops at 4.2 cm
    for k in ("2cm", "4cm"):
        want = (fine["force_n_at"][k] - coarse["force_n_at"][k]) / fine["force_n_at"][k]
        assert step["relative_change"][k] == pytest.approx(want)
    again = run_fidelity(FidelityConfig(**{**cfg.__dict__, "force": True}), progress=False)
    assert [c["source"] for c in again["cases"]] == ["cached", "cached"]
    assert [c["force_n_at"] for c in again["cases"]] == [c["force_n_at"] for c in first["cases"]]


def test_the_shipped_one_centimetre_curve_is_a_cached_case(tmp_path):
    cfg = FidelityConfig(materials=("sand",), depths=(0.14,), soles=("foot",), voxels=(0.01,), out=tmp_path / "f")
    (case,) = run_fidelity(cfg, progress=False)["cases"]
    assert case["source"] == "shipped"
    assert 250 < case["force_n_at"]["2cm"] < case["force_n_at"]["4cm"] < case["force_n_at"]["6cm"]
    doc = json.loads((tmp_path / "f" / "fidelity.json").read_text())
    assert doc["cases"][0]["settings_sha256"] == case["settings_sha256"]


def test_an_unknown_sole_is_refused(tmp_path):
    res = subprocess.run([sys.executable, "-m", "softtrack.cli", "fidelity", "--soles", "lava", "--out",
                          str(tmp_path / "x")], capture_output=True, text=True)
    assert res.returncode == 2 and "--soles" in res.stderr
    assert not (tmp_path / "x").exists()


def test_static_hold_sinks_deeper_under_a_heavier_load_and_fills_the_table(tmp_path):
    from softtrack.probes.force_depth import ForceDepthConfig, sole_shapes, static_hold
    from softtrack.soil.mpm import cpu_profile

    shapes, sole = sole_shapes("plate")
    light, heavy = (static_hold(ForceDepthConfig(mpm=cpu_profile(0.08), hold_load_n=w), "sand", 0.06, shapes, sole)
                    for w in (100.0, 400.0))
    assert light["finite"] and heavy["finite"]
    assert 0 < light["sinkage_m"] < heavy["sinkage_m"] < 0.06, (light["sinkage_m"], heavy["sinkage_m"])
    cfg = FidelityConfig(materials=("sand",), depths=(0.06,), soles=("plate",), voxels=(0.08,), drag=False,
                         hold_load_n=163.5, out=tmp_path / "h")
    (case,) = run_fidelity(cfg, progress=False)["cases"]
    assert case["static_sinkage_m"] is not None and case["static_sinkage_m"] > 0
