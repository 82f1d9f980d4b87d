"""The soil convergence study's pipeline at coarse voxels: cases computed once, cached by their
settings hash, reused on a rerun; shipped reference curves count as cached; the voxel-to-voxel
change in the table is computed from the cases' own forces."""

import json

import numpy as np
import pytest

from conftest import run_main
from softtrack.probes.fidelity import FidelityConfig, run_fidelity


def _mine(result, **match):
    return [c for c in result["cases"] if all(c[k] == v for k, v in match.items())]


@pytest.fixture(scope="module")
def small_study(tmp_path_factory):
    """Two coarse voxels of one 6 cm sand plate case at the reference speed, run once for the tests of this
    module (the convergence series are made of reference-speed cases)."""
    cfg = FidelityConfig(materials=("sand",), depths=(0.06,), soles=("plate",), voxels=(0.08, 0.06), drag=False,
                         out=tmp_path_factory.mktemp("fidelity") / "fid")
    return cfg, run_fidelity(cfg, progress=False)


@pytest.mark.long
def test_small_study_caches_its_cases_and_reports_the_change_between_voxels(small_study):
    cfg, first = small_study
    tmp = cfg.out.parent
    mine = _mine(first, in_this_run=True)
    assert [c["source"] for c in mine] == ["computed", "computed"]
    assert len(list((tmp / "fid" / "cases").glob("*.json"))) == 2
    assert (tmp / "fid" / "force_depth.png").is_file() and (tmp / "fid" / "convergence.png").is_file()
    assert {c["source"] for c in first["cases"] if not c["in_this_run"]} == {"shipped"}  # the table covers them too
    coarse, fine = mine
    (series,) = [s for s in first["series"] if s["bed_depth_m"] == 0.06 and s["sole"] == "plate"]  # not the shipped 6 cm foot
    (step,) = series["steps"]
    assert (step["from_voxel_m"], step["to_voxel_m"]) == (0.08, 0.06)
    assert fine["force_n_at"]["6cm"] is None and step["relative_change"]["force_6cm_n"] is None  # stops at 4.2 cm
    for k in ("2cm", "4cm"):
        want = (fine["force_n_at"][k] - coarse["force_n_at"][k]) / fine["force_n_at"][k]
        assert step["relative_change"][f"force_{k}_n"] == pytest.approx(want)
        pair = series["finest_pair"][f"force_{k}_n"]
        assert pair["relative_change"] == pytest.approx(want) and pair["converged"] == (abs(want) < 0.2)
    again = run_fidelity(FidelityConfig(**{**cfg.__dict__, "force": True}), progress=False)
    assert [c["source"] for c in _mine(again, in_this_run=True)] == ["cached", "cached"]
    assert [c["force_n_at"] for c in _mine(again, in_this_run=True)] == [c["force_n_at"] for c in mine]


def test_the_page_shows_the_tables_numbers_and_the_band_of_the_finest_curves(small_study, tmp_path):
    import re

    cfg, res = small_study
    page = (cfg.out / "fidelity.html").read_text()
    assert page.startswith("<!doctype html>") and page.count("<img") == 3  # force-depth, convergence, band
    (mine,) = _mine(res, in_this_run=True, voxel_m=0.08)
    assert f"<td>{mine['force_n_at']['2cm']:.0f}</td>" in page
    # the band check covers the finest 14 cm curves (the shipped 1 cm ones), each depth with a verdict
    band = res["band"]["curves"]
    assert set(band) >= {"sand foot voxel 0.01", "sand plate voxel 0.01", "mud foot voxel 0.01"}
    assert len(re.findall(r"<td>(inside|BELOW|ABOVE)</td>", page)) == 4 * len(band)
    assert res["reference_settings"]["voxel_m"] == 0.01
    from test_view import CHROMIUM, check_page

    if CHROMIUM is not None:  # the page in a real browser: no console error, every figure decoded
        got = check_page(cfg.out / "fidelity.html", tmp_path / "screenshots")
        assert "Verdict." in got["text"]


def test_artefacts_of_a_synthetic_curve_with_a_known_saw_tooth():
    from softtrack.probes.fidelity import artefacts

    h, dt, v = 0.02, 0.005, 0.05
    down = np.linspace(0.01, -0.098, int(round(0.108 / (v * dt))) + 1)
    z = np.concatenate([down, down[::-1][1:]])
    depth = np.maximum(0.004 - z, 0.0)  # contact 4 mm above the surface
    f = 1.0e4 * depth * (1 + 0.1 * np.sin(2 * np.pi * depth / h))
    doc = {"settings": {"voxel_m": h},
           "vertical": [{"speed_mps": v, "sole_z_m": z.tolist(), "force_z_n": f.tolist(), "loading_samples": len(down)}]}
    a = artefacts(doc)
    assert a["onset_height_m"] == pytest.approx(0.0035, abs=0.0006) and a["onset_height_voxels"] == pytest.approx(0.175, abs=0.03)
    assert a["sawtooth_period_m"] == pytest.approx(h, rel=0.15)
    assert 0.03 < a["sawtooth_rms_relative"] < 0.09  # 10 % amplitude, RMS ~ 7 %, less where the average bends
    assert a["sawtooth_rms_relative_short_window"] <= a["sawtooth_rms_relative"]
    flat = artefacts({**doc, "vertical": [{**doc["vertical"][0], "force_z_n": (1.0e4 * depth).tolist()}]})
    assert flat["sawtooth_rms_relative"] < 0.1 * a["sawtooth_rms_relative"]


def test_richardson_extrapolation_matches_a_hand_computed_series():
    from softtrack.probes.fidelity import richardson

    # f(h) = 100 + 400 h^1 (order 1): 4 / 2 / 1 cm give 116, 108, 104; the limit is 100
    r = richardson([(0.04, 116.0), (0.02, 108.0), (0.01, 104.0)])
    assert r["observed_order"] == pytest.approx(1.0) and r["extrapolated"] == pytest.approx(100.0)
    assert r["finest_vs_extrapolated"] == pytest.approx(0.04)
    # order 2: f = 50 - 1e4 h^2 -> 34, 46, 49; limit 50
    r2 = richardson([(0.04, 34.0), (0.02, 46.0), (0.01, 49.0)])
    assert r2["observed_order"] == pytest.approx(2.0) and r2["extrapolated"] == pytest.approx(50.0)
    assert richardson([(0.04, 100.0), (0.02, 200.0), (0.01, 150.0)])["extrapolated"] is None  # sign change
    assert richardson([(0.04, 100.0), (0.02, 110.0), (0.01, 130.0)])["extrapolated"] is None  # growing changes
    assert "halve" in richardson([(0.08, 1.0), (0.02, 2.0), (0.01, 2.5)])["reason"]


def test_the_shipped_one_centimetre_curve_is_a_cached_case(tmp_path):
    from softtrack.hashing import sha256_json
    from softtrack.probes.fidelity import case_configs, shipped_by_hash
    from softtrack.probes.force_depth import case_settings

    cfg = FidelityConfig(materials=("sand",), depths=(0.14,), soles=("foot",), voxels=(0.01,), out=tmp_path / "f")
    # first the keys: a setting added without its old value in LATER_MPM_FIELDS moves every shipped curve's key, and
    # the run below would then compute a 1 cm MPM case for hours instead of failing
    keys = [sha256_json(case_settings(fd, m, d)) for fd, m, d in case_configs(cfg)]
    assert all(k in shipped_by_hash() for k in keys), "an MPM setting moved the shipped curves' keys: LATER_MPM_FIELDS"
    (case,) = _mine(run_fidelity(cfg, progress=False), in_this_run=True)
    assert case["source"] == "shipped"
    assert 250 < case["force_n_at"]["2cm"] < case["force_n_at"]["4cm"] < case["force_n_at"]["6cm"]
    doc = json.loads((tmp_path / "f" / "fidelity.json").read_text())
    assert case["settings_sha256"] in [c["settings_sha256"] for c in doc["cases"]]


def test_an_unknown_sole_is_refused(tmp_path, capsys):
    code, _, err = run_main(capsys, "fidelity", "--soles", "lava", "--out", str(tmp_path / "x"))
    assert code == 2 and "--soles" in err
    assert not (tmp_path / "x").exists()


@pytest.mark.long
def test_static_hold_sinks_deeper_under_a_heavier_load_and_fills_the_table(tmp_path):
    from softtrack.probes.force_depth import ForceDepthConfig, sole_shapes, static_hold
    from softtrack.soil.mpm import cpu_profile

    shapes, sole = sole_shapes("plate")
    light, heavy = (static_hold(ForceDepthConfig(mpm=cpu_profile(0.08), hold_load_n=w, hold_s=0.5), "sand", 0.06,
                                shapes, sole) for w in (100.0, 400.0))
    assert light["finite"] and heavy["finite"]
    assert 0 < light["sinkage_m"] < heavy["sinkage_m"] < 0.06, (light["sinkage_m"], heavy["sinkage_m"])
    cfg = FidelityConfig(materials=("sand",), depths=(0.06,), soles=("plate",), voxels=(0.08,), drag=False,
                         speeds_mps=(), hold_load_n=163.5, out=tmp_path / "h")
    res = run_fidelity(cfg, progress=False)
    (case,) = _mine(res, in_this_run=True)
    assert case["kind"] == "hold" and case["force_n_at"] is None
    assert case["static_sinkage_m"] is not None and case["static_sinkage_m"] > 0
    (s,) = [s for s in res["series"] if s["bed_depth_m"] == 0.06 and s["sole"] == "plate"]
    assert s["voxels"][0]["static_sinkage_m"] == case["static_sinkage_m"]


def test_sole_hull_is_a_closed_outward_convex_mesh_around_the_capsules():
    from scipy.spatial import Delaunay

    from softtrack.probes.force_depth import sole_shapes

    (hull,), sole = sole_shapes("hull")
    shapes, sole_foot = sole_shapes("foot")
    assert hull.kind == "mesh" and sole == sole_foot
    v, tris = np.array(hull.mesh[0]), np.array(hull.mesh[1])
    # closed and outward: the divergence theorem gives a positive volume, every edge is shared by two faces
    vol = np.einsum("ij,ij->i", v[tris[:, 0]], np.cross(v[tris[:, 1]], v[tris[:, 2]])).sum() / 6
    assert vol > 0
    edges = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)
    # it contains every capsule's axis end points and lowest point
    inside = Delaunay(v)
    for s in shapes:
        assert inside.find_simplex(np.array(s.pos)[None])[0] >= 0
    assert v[:, 2].min() == pytest.approx(sole, abs=1e-9)
    # and Newton's MPM takes it as a collider (8 cm voxel, a few ticks)
    from softtrack.probes.force_depth import drive
    from softtrack.probes.guided import guided_soil
    from softtrack.soil.mpm import cpu_profile

    soil = guided_soil("sand", 0.06, cpu_profile(0.08), 1.0e6, (hull,))
    z = np.linspace(0.01, -0.03, 9)
    F = drive(soil, np.stack([np.zeros(9), np.zeros(9), z - sole], axis=1), 0.005)
    assert np.isfinite(F).all() and F[-1, 2] > 0


def test_sole_plan_areas_order_foot_hull_plate():
    from softtrack.probes.force_depth import sole_projected_area, sole_shapes

    (box,), _ = sole_shapes("plate")
    assert sole_projected_area("plate") == pytest.approx(4 * box.size[0] * box.size[1])
    shapes, _ = sole_shapes("foot")
    separate = sum(4 * s.size[0] * s.size[1] + np.pi * s.size[0] ** 2 for s in shapes)  # no overlaps counted
    foot, hull = sole_projected_area("foot"), sole_projected_area("hull")
    assert foot < separate  # the capsules overlap in plan
    assert foot < hull < sole_projected_area("plate")
    assert foot == pytest.approx(0.01198, rel=0.01)


def test_later_mpm_settings_enter_a_case_key_only_when_set():
    from dataclasses import replace

    from softtrack.hashing import sha256_json
    from softtrack.probes.force_depth import ForceDepthConfig, case_settings, sole_shapes
    from softtrack.probes.guided import guided_soil
    from softtrack.soil.mpm import cpu_profile

    base = ForceDepthConfig(sole="plate", mpm=cpu_profile(0.08))
    plain = case_settings(base, "sand", 0.06)
    assert "collider_margin_m" not in plain["mpm"] and "particles_per_voxel" not in plain["mpm"]
    assert "settle_s" not in plain
    moved = case_settings(replace(base, mpm=replace(base.mpm, collider_margin_m=-0.02), settle_s=0.5), "sand", 0.06)
    assert moved["mpm"]["collider_margin_m"] == -0.02 and moved["settle_s"] == 0.5
    assert sha256_json(moved) != sha256_json(plain)
    # the margin reaches Newton's model on the sole's shapes only
    shapes, _ = sole_shapes("plate")
    soil = guided_soil("sand", 0.06, replace(cpu_profile(0.08), collider_margin_m=-0.02), 1.0e6, shapes)
    margin, body = soil.model.shape_margin.numpy(), soil.model.shape_body.numpy()
    assert np.allclose(margin[body >= 0], -0.02) and np.allclose(margin[body < 0], 0.0)
