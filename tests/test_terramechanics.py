"""The independent terramechanics check against values computed by hand (not by this code)."""

import math

import numpy as np
import pytest

from conftest import run_main
from softtrack.probes import terramechanics as T

PLATE_B, PLATE_L = 0.0725, 0.206  # the left-foot plate footprint (m)


def test_bekker_dry_sand_at_2_cm_under_the_foot_plate():
    # by hand: (990 / 0.0725 + 1,528,430) * 0.02^1.1 = 1,542,085 * 0.013525 = 20,857 Pa
    assert T.bekker_pressure(0.02, PLATE_B, T.DRY_SAND) == pytest.approx(20_857, rel=2e-3)
    assert T.bekker_pressure(-0.01, PLATE_B, T.DRY_SAND) == 0.0  # above the surface: no pressure


def test_bearing_factors_for_our_sands_friction_angle():
    # tan(phi) = 0.75: tan(45 deg + phi/2) = 2 exactly, so N_q = 4 e^(0.75 pi) = 42.203,
    # N_gamma = 2 * 43.203 * 0.75 = 64.80, N_c = 41.203 / 0.75 = 54.94
    nc, nq, ng = T.bearing_factors(math.degrees(math.atan(0.75)))
    assert nq == pytest.approx(42.203, rel=1e-4)
    assert ng == pytest.approx(64.80, rel=1e-3)
    assert nc == pytest.approx(54.94, rel=1e-3)
    assert T.bearing_factors(0.0) == (math.pi + 2.0, 1.0, 0.0)  # undrained clay: Prandtl's 5.14


def test_bearing_capacity_of_the_foot_plate_at_6_cm_in_our_sand():
    # by hand: gamma = 1600 * 9.81 = 15,696 N/m^3, B/L = 0.35194, s_q = 1.26396, s_gamma = 0.85922;
    # q_u = 15,696 * 0.06 * 42.203 * 1.26396 + 0.5 * 15,696 * 0.0725 * 64.80 * 0.85922
    #     = 50,236 + 31,679 = 81,915 Pa
    q = T.bearing_capacity(0.0, math.degrees(math.atan(0.75)), 1600 * 9.81, PLATE_B, PLATE_L, 0.06)
    assert q == pytest.approx(81_915, rel=2e-3)


def test_rft_generic_coefficients_and_the_plate_force():
    _, az = T.rft_alpha_generic(0.0, math.pi / 2)
    assert az == pytest.approx(1.0, abs=1e-12)  # 0.206 + 0.169 + 0.212 + 0.358 + 0.055
    # zeta 1 N/cm^3, 6 cm deep, 149.35 cm^2: 6 * 149.35 = 896.1 N
    assert T.rft_plate_force(0.06, PLATE_B * PLATE_L, 1.0) == pytest.approx(896.1, rel=1e-3)
    z = np.linspace(0.0, 0.08, 9)
    assert T.rft_zeta_implied(z, 2.5 * T.rft_plate_force(z, 0.01, 1.0), 0.01) == pytest.approx(2.5)


def test_band_spans_its_curves():
    z = np.array([0.02, 0.04, 0.06])
    band = T.classical_band(z, PLATE_B, PLATE_L, 1600.0, math.degrees(math.atan(0.75)))
    stack = np.stack(list(band["curves"].values()))
    assert np.array_equal(band["low"], stack.min(0)) and np.array_equal(band["high"], stack.max(0))
    assert np.all(band["low"] < band["high"])
    # the bearing capacity row at 6 cm is the hand value above times the plate area
    assert band["curves"]["bearing capacity (ours)"][2] == pytest.approx(81_915 * PLATE_B * PLATE_L, rel=2e-3)


def test_undrained_band_of_our_mud_by_hand():
    # phi = 0: N_c = pi + 2 = 5.142, s_c = 1 + (B/L)/N_c; c_u = 300/sqrt(2) = 212.1 Pa (low) and
    # 300 + 100 * 0.05 / 0.0725 = 369.0 Pa (high); overburden 1500 * 9.81 * D
    z = np.array([0.02, 0.06])
    band = T.undrained_band(z, PLATE_B, PLATE_L, 1500.0, 300.0, 100.0, 0.05)
    sc = 1 + (PLATE_B / PLATE_L) / 5.1416
    for c, row in ((212.13, band["low"]), (368.97, band["high"])):
        want = (c * 5.1416 * sc + 1500 * 9.81 * z) * PLATE_B * PLATE_L
        np.testing.assert_allclose(row, want, rtol=1e-3)
    assert band["low"][0] == pytest.approx(21.8, abs=0.1) and band["high"][1] == pytest.approx(43.5, abs=0.1)


def test_probe_band_command_on_the_shipped_curves(tmp_path, capsys):
    import json

    out = tmp_path / "band"
    code, _, err = run_main(capsys, "probe", "band", "--out", str(out))
    assert code == 0, err[-1500:]
    doc = json.loads((out / "band.json").read_text())
    assert doc["curves"] and (out / "band.png").is_file()
    assert {r["material"] for r in doc["curves"].values()} == {"sand", "mud"}
    for row in doc["curves"].values():
        z = np.array(row["depths_m"])
        band = (T.classical_band(z, PLATE_B, PLATE_L, 1600.0, math.degrees(math.atan(0.75))) if row["material"] == "sand"
                else T.undrained_band(z, PLATE_B, PLATE_L, 1500.0, 300.0, 100.0, 0.05))
        # pressures on the footprint carried on the sole's own plan area (the plate's is the footprint)
        scale = row["sole_area_m2"] / (PLATE_B * PLATE_L)
        if row["sole"] == "plate":
            assert scale == pytest.approx(1.0, abs=1e-3)
        else:
            assert 0.75 < scale < 0.85  # the seven capsules' union: 0.0120 of 0.0149 m^2
        np.testing.assert_allclose(row["band_low_n"], band["low"] * scale)
        np.testing.assert_allclose(row["band_high_n"], band["high"] * scale)
        mpm, lo, hi = (np.array(row[k]) for k in ("mpm_force_n", "band_low_n", "band_high_n"))
        assert row["inside"] == ((mpm >= lo) & (mpm <= hi)).tolist()
    code, _, err = run_main(capsys, "probe", "band", "--curves", "lava", "--out", str(tmp_path / "x"))
    assert code == 2 and "no shipped curve 'lava'" in err
    assert not (tmp_path / "x").exists()
