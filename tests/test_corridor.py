"""The MPM corridor: only the material near the placed reference path is simulated."""

import json

import numpy as np

from softtrack.soil.setup import corridor_spec
from softtrack.terrain.geometry import PATCH_X, PATCH_Y, bed_for_depth
from softtrack.terrain.map import build_map


def test_corridor_is_the_paths_box_grown_by_the_margin_inside_the_patch():
    tile = build_map(0).tiles_of("sand")[0]
    bed = bed_for_depth(0.14)
    ox, oy = tile.origin
    path = np.array([[ox + 0.1, oy + 0.5], [ox + 1.2, oy + 0.6], [ox + 2.0, oy + 0.4]])
    spec = corridor_spec(tile, bed, path, 0.3)
    assert spec.patch_x == (PATCH_X[0], min(PATCH_X[1], 2.3)) and np.allclose(spec.patch_y, (0.1, 0.9))
    assert all(spec.patch_x[0] <= s.x0 < s.x1 <= spec.patch_x[1] for s in spec.strips)
    assert {s.material for s in spec.strips} == {"sand"}
    # a path that never comes near the patch keeps the whole patch (None)
    far = np.array([[ox - 1.5, oy + 5.0], [ox - 1.0, oy + 5.0]])
    assert corridor_spec(tile, bed, far, 0.3) is None
    assert PATCH_Y[1] > 0.9  # the corridor is narrower than the patch


def test_evaluate_with_a_corridor_simulates_fewer_particles(tmp_path):
    out = tmp_path / "c"
    from softtrack.cli import main

    assert main(["evaluate", "--soil", "mpm", "--voxel", "0.08", "--families", "sand", "--clips", "dev:dev1_8s",
                 "--duration", "0.1", "--corridor", "0.5", "--out", str(out)]) == 0
    doc = json.loads((out / "evaluation.json").read_text())
    full = 13200  # one 14 cm sand patch at 8 cm (tests/test_terrain.py checks the layout)
    per = doc["soil"]["particles_per_world"]
    assert len(per) == 1 and all(0 < p < full for p in per), per
    assert doc["families"]["sand"]["task_failures"] == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["soil"]["corridor_m"] == 0.5
