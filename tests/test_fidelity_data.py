"""The MPM reference curves shipped in the package (src/softtrack/data/fidelity/): intact, and shaped
as the probe measured them (a loading force that grows with depth past the first centimetre)."""

import json
from importlib import resources

import numpy as np
import pytest

from softtrack.hashing import sha256_json

FILES = sorted(p.name for p in resources.files("softtrack").joinpath("data", "fidelity").iterdir()
               if p.name.endswith(".json"))


def test_there_is_a_shipped_reference_curve():
    assert FILES


@pytest.mark.parametrize("name", FILES)
def test_reference_curve_is_intact_and_grows_with_depth(name):
    doc = json.loads(resources.files("softtrack").joinpath("data", "fidelity", name).read_text())
    assert sha256_json(doc["settings"]) == doc["settings_sha256"]
    assert doc["command"].startswith(("softtrack probe force-depth", "softtrack fidelity")) and doc["code_revision"]["revision"]
    if not doc["vertical"]:  # a static hold: the sole came to rest inside the bed
        h = doc["hold"]
        assert h["finite"] and 0 < h["sinkage_m"] < doc["settings"]["bed_depth_m"]
        assert abs(h["force_last_0.2s_n"] - h["load_n"]) < 0.2 * h["load_n"]  # at rest: the material carries the load
        return
    (v,) = doc["vertical"]
    n = v["loading_samples"]
    depth = -np.array(v["sole_z_m"][:n])
    force = np.array(v["force_z_n"][:n])
    # 1 cm bins of sole depth from 1 cm to the deepest loaded point: each bin's mean above the last
    edges = np.arange(0.01, depth.max(), 0.01)
    means = [force[(depth >= a) & (depth < a + 0.01)].mean() for a in edges[:-1]]
    assert len(means) >= 2 and np.all(np.diff(means) > 0), np.round(means)


def test_the_shipped_study_summary_recomputes_from_its_own_rows():
    """data/fidelity_study.json: every series' change between its two finest voxels is the one its voxel rows
    give, and every shipped 1 cm curve's table forces are the ones its curve gives."""
    from softtrack.probes.fidelity import TABLE_DEPTHS_M
    from softtrack.probes.reference_curves import loading_force, shipped_by_hash

    path = resources.files("softtrack").joinpath("data", "fidelity_study.json")
    if not path.is_file():
        pytest.skip("no study summary shipped yet")
    doc = json.loads(path.read_text())
    for s in doc["series"]:
        for q, f in s["finest_pair"].items():
            a, b = f["values"]
            if f["relative_change"] is not None:
                assert f["relative_change"] == pytest.approx((b - a) / b)
                assert f["converged"] == (abs(f["relative_change"]) < doc["converged_below"])
    shipped = shipped_by_hash()
    rows = {r["settings_sha256"]: r for r in doc["cases"]}
    checked = 0
    for key, curve in shipped.items():
        if key in rows and curve["vertical"]:
            want = loading_force(curve, TABLE_DEPTHS_M)
            got = list(rows[key]["force_n_at"].values())
            assert got == pytest.approx(want, nan_ok=True) if None not in want else got == want
            checked += 1
    assert checked >= 3
