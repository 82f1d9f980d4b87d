"""The surrogate's fit to the shipped MPM reference curves: bounded parameters, held-out verdict, the
surrogate's own static hold, and the preset it writes loading as a preset."""

import json

import numpy as np
import pytest

from conftest import run_main
from softtrack.probes import reference_fit as R
from softtrack.soil.surrogate import HANDSET_MATERIALS, load_materials


def test_the_shipped_curves_are_reference_cases_by_depth_and_speed():
    cases = R.reference_cases("shipped", "sand", 0.01)
    assert 0.14 in cases
    per = cases[0.14]
    assert 0.05 in per["vertical"] and "drag" in per
    assert all(d["settings"]["sole"] == "foot" for d in per["vertical"].values())
    assert R.reference_cases("shipped", "sand", 0.02) == {}  # no shipped 2 cm case


def test_surrogate_hold_sinks_deeper_under_more_weight():
    from softtrack.probes.guided import left_foot_shapes

    _, sole = left_foot_shapes()
    light, heavy = (R.surrogate_hold("sand", 0.14, HANDSET_MATERIALS["sand"], w, 0.5, sole) for w in (80.0, 320.0))
    assert 0 < light["sinkage_m"] < heavy["sinkage_m"] < 0.14


def test_verdict_counts_only_held_out_checks_against_the_bars():
    ok = {"rms_relative_force_error": 0.1, "sinkage_error_m": 0.002, "held_out": True}
    fitted_bad = {"rms_relative_force_error": 0.9, "sinkage_error_m": 0.05, "held_out": False}
    report = {"sand": {"errors": {"0.14": {"fit": fitted_bad, "heldout": ok},
                                  "0.06": {"fit": ok, "drag": {**ok, "rms_relative_force_error": 0.31},
                                           "hold": {"load_n": 163.5, "sinkage_error_m": 0.013, "held_out": True}}}}}
    v = R.verdict(report)
    assert not v["calibrated"] and v["held_out_checks"] == 5  # 14 cm: heldout + its sinkage; 6 cm: fit, drag, hold
    assert len(v["bar_misses"]) == 2
    assert any("6 cm drag" in m for m in v["bar_misses"]) and any("static hold" in m for m in v["bar_misses"])
    assert R.verdict({"sand": {"errors": {"0.14": {"fit": fitted_bad}}}})["label"].endswith("no held-out probe to check it on")
    good = {"sand": {"errors": {"0.14": {"heldout": ok}}}}
    assert R.verdict(good)["calibrated"]


def test_reference_fit_on_the_shipped_mud_curve_stays_in_its_bounds(tmp_path, capsys):
    out = tmp_path / "cal"
    code, _, err = run_main(capsys, "calibrate", "--reference", "shipped", "--voxel", "0.01", "--materials", "mud",
                            "--depths", "0.14", "--max-evaluations", "4", "--out", str(out))
    assert code == 0, err[-2000:]
    doc = json.loads((out / "surrogate_preset.json").read_text())
    mud = doc["materials"]["mud"]
    fitted = doc["errors"]["mud"]["fitted"]
    assert "floor_length" not in fitted and mud["floor_length"] == 0.0  # one bed depth cannot tell the floor
    assert "viscosity" not in fitted and mud["viscosity"] == 100.0  # the MPM mud's own
    for k in fitted:
        lo, hi = R.REFERENCE_BOUNDS["mud"][k]
        assert lo * (1 - 1e-9) <= mud[k] <= hi * (1 + 1e-9), (k, mud[k])
    assert doc["fitted_to"]["voxel_m"] == 0.01 and doc["code_revision"] and doc["date"]
    # the shipped mud cases: the fitted 0.05 m/s curve with its drag, and held out the 0.10 m/s curve and the hold
    assert doc["held_out_checks"] == 2 and doc["label"] == R.verdict(doc["errors"])["label"]
    row = doc["errors"]["mud"]["errors"]["0.14"]
    assert row["heldout"]["held_out"] and row["hold"]["held_out"] and not row["fit"]["held_out"]
    (hashes,) = doc["errors"]["mud"]["reference_cases"].values()
    assert len(hashes) == 3 and all(len(h) == 64 for h in hashes)
    mats, info = load_materials(str(out / "surrogate_preset.json"))
    assert mats["mud"].relax_K == pytest.approx(mud["relax_K"]) and info["calibrated"] is False
    e = doc["errors"]["mud"]["errors"]["0.14"]["fit"]
    assert np.isfinite(e["rms_relative_force_error"]) and np.isfinite(e["sinkage_error_m"])
    # even a few evaluations move the fit below the hand-set preset's error on the same curve
    from softtrack.probes.guided import left_foot_shapes

    _, sole = left_foot_shapes()
    data = {0.14: R._data(R.reference_cases("shipped", "mud", 0.01), 0.14, 0.05, 0.10, sole)}
    hand = R.validate_material("mud", HANDSET_MATERIALS["mud"], data, 0.01, sole, [0.14])["0.14"]["fit"]
    assert e["rms_relative_force_error"] < hand["rms_relative_force_error"]
    code, _, err = run_main(capsys, "calibrate", "--reference", "shipped", "--voxel", "0.02", "--materials", "mud",
                            "--out", str(tmp_path / "x"))
    assert code == 2 and "no mud foot case at voxel 0.02" in err
    assert not (tmp_path / "x").exists()


def test_the_shipped_reference_preset_is_traceable_bounded_and_labelled_by_its_own_errors():
    from softtrack.probes.reference_curves import shipped_by_hash
    from softtrack.soil.surrogate import REFERENCE_PRESET

    mats, info = load_materials(REFERENCE_PRESET)
    assert info["fitted_to"]["voxel_m"] == 0.01 and info["fitted_to"]["sole"] == "foot"
    v = R.verdict(info["errors"])
    assert info["calibrated"] == v["calibrated"] and info["bar_misses"] == v["bar_misses"]
    assert info["label"] == v["label"]
    shipped = shipped_by_hash()
    for m, rep in info["errors"].items():
        for k, (lo, hi) in R.REFERENCE_BOUNDS[m].items():
            assert lo * (1 - 1e-9) <= getattr(mats[m], k) <= hi * (1 + 1e-9), (m, k)
        for depth, hashes in rep["reference_cases"].items():
            # every case it was fitted or judged on ships in the package, so a reviewer can refit it
            assert hashes and all(h in shipped for h in hashes), (m, depth)
    assert mats["sand"].relax_K > 0 and mats["mud"].relax_K > 0
    # fitted to two bed depths, the floor term is in use; the default soil is this preset exactly when it
    # meets its bars (the rule), else the hand-set one stays
    assert all("floor_length" in rep["fitted"] and getattr(mats[m], "floor_length") > 0
               for m, rep in info["errors"].items())
    from softtrack.soil.surrogate import HANDSET_PRESET, SurrogateConfig

    assert SurrogateConfig().preset == (REFERENCE_PRESET if info["calibrated"] else HANDSET_PRESET)


def test_surrogate_hold_stops_at_the_bed_floor():
    from softtrack.probes.guided import left_foot_shapes

    _, sole = left_foot_shapes()
    weak = HANDSET_MATERIALS["mud"].__class__(**{**HANDSET_MATERIALS["mud"].__dict__, "k_phi": 10.0, "yield_stress": 0.0,
                                                 "viscosity": 0.0})
    held = R.surrogate_hold("mud", 0.06, weak, 300.0, 0.5, sole)
    assert held["sinkage_m"] == pytest.approx(0.06, abs=1e-9)  # on the floor, not below it
