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
    assert doc["command"].startswith("softtrack probe force-depth") and doc["code_revision"]["revision"]
    (v,) = doc["vertical"]
    n = v["loading_samples"]
    depth = -np.array(v["sole_z_m"][:n])
    force = np.array(v["force_z_n"][:n])
    # 1 cm bins of sole depth from 1 cm to the deepest loaded point: each bin's mean above the last
    edges = np.arange(0.01, depth.max(), 0.01)
    means = [force[(depth >= a) & (depth < a + 0.01)].mean() for a in edges[:-1]]
    assert len(means) >= 5 and np.all(np.diff(means) > 0), np.round(means)
