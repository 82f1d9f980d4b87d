"""Calibration helpers on constructed curves; the full MPM fit is a slow test."""

import json
from dataclasses import replace

import numpy as np
import pytest

from softtrack.probes import calibrate as K
from softtrack.soil.mpm import cpu_profile


def test_voxel_average_removes_a_per_voxel_sawtooth():
    x = np.linspace(0, 0.16, 321)
    voxel = 0.02
    saw = 100 + 50 * ((x / voxel) % 1.0 - 0.5)
    avg = K.voxel_average(x, saw, voxel)
    inner = (x > voxel) & (x < x[-1] - voxel)
    assert np.abs(avg[inner] - 100).max() < 3.0 and np.abs(saw[inner] - 100).max() > 20


def test_errors_on_constructed_curves():
    z = np.concatenate([np.linspace(0.01, -0.05, 61), np.linspace(-0.05, 0.01, 61)[1:]])
    F = np.where(z < 0, -z * 8000.0, 0.0)
    curve = {"travel": z, "F": F, "axis": 2}
    same = np.zeros((len(z), 3))
    same[:, 2] = K.voxel_average(z, F, 0.01)
    e = K.errors(curve, same, 0.01)
    assert e["rms_relative_force_error"] < 1e-9 and e["sinkage_error_m"] < 1e-9
    off = same * 1.3
    assert K.errors(curve, off, 0.01)["rms_relative_force_error"] == pytest.approx(0.3, rel=1e-6)


@pytest.mark.slow
def test_calibrate_end_to_end_small(tmp_path):
    cfg = K.CalibrateConfig(materials=("sand",), depths=(0.06,), mpm=cpu_profile(0.08), out=tmp_path, max_evaluations=8)
    preset = K.run_calibrate(cfg, progress=lambda *a: None)
    assert preset["fitted_to"]["voxel_m"] == 0.08
    # the label follows the bars (an 8 cm voxel, 8 evaluations: it misses, and says so)
    assert preset["calibrated"] == (not preset["bar_misses"]) and ("NOT" in preset["label"]) == bool(preset["bar_misses"])
    assert (tmp_path / "surrogate_preset.json").is_file() and (tmp_path / "calibration_sand.png").is_file()
    e = preset["errors"]["sand"]["errors"]["0.06"]
    assert np.isfinite(e["heldout"]["rms_relative_force_error"])
    # --device cpu given explicitly: the same fit (from the same cached MPM curves), every part's device recorded
    again = K.run_calibrate(replace(cfg, device="cpu", out=tmp_path / "explicit", reuse_curves=tmp_path),
                            progress=lambda *a: None)
    assert again["materials"] == preset["materials"]
    devices = json.loads((tmp_path / "explicit" / "receipt.json").read_text())["devices"]
    assert devices == {"mpm_reference_curves": "cpu", "closed_loop": "cpu", "surrogate_fit": "cpu"}
    v = K.run_calibrate(K.CalibrateConfig(materials=("sand",), depths=(0.06,), mpm=cpu_profile(0.08), out=tmp_path / "v",
                                          validate=tmp_path / "surrogate_preset.json"), progress=lambda *a: None)
    assert "sand@0.06" in v["heldout"]
    json.dumps(v)
