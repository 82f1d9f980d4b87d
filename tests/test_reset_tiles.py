"""Every reset on a free tile of the environment's family, on soil backends too (report section 8),
and material-world isolation checked in runs (sections 3, 15): real MuJoCo host, real surrogate and
Newton MPM at a coarse voxel."""

import json

import numpy as np
import pytest

from softtrack.eval.evaluate import EvaluateConfig, make_tasks
from softtrack.motion.library import resolve_clips
from softtrack.soil.config import SoilConfig
from softtrack.soil.coupling import CouplingError
from softtrack.soil.mpm import MPMConfig
from softtrack.soil.setup import build_world, move_to_tile
from softtrack.terrain.map import build_map
from softtrack.terrain.placement import Placer


def setup(soil: str, families, voxel=0.08):
    cfg = EvaluateConfig(soil=SoilConfig(backend=soil, depth=0.06, mpm=MPMConfig(voxel=voxel)), families=tuple(families))
    tasks = make_tasks(cfg.families, resolve_clips(("dev",))[:1])
    placer = Placer(build_map(0), seed=3)
    host, coupling = build_world(cfg.soil, [t.family for t in tasks], placer)
    return cfg, tasks, placer, host, coupling


def test_surrogate_world_follows_its_environment_to_a_new_tile():
    _, _, placer, host, coupling = setup("surrogate", ("sand", "mixed_rocks"))
    soil = coupling.soil
    rocks = [t for t in placer.terrain.tiles_of("mixed_rocks") if t.index != host.tile_keys[1]]
    new = rocks[0]
    before_sand = soil.world_digest(0)
    move_to_tile(host, coupling, 1, new, 0.06)
    assert host.tile_keys[1] == new.index
    assert np.allclose(soil.offset[1, :2], new.origin)
    # the material map of the new tile: rock cells carry no soil
    r = new.rocks[0]
    i = int((r.cx - soil.x0) / soil.cfg.cell)
    j = int((r.cy - soil.y0) / soil.cfg.cell)
    assert soil.mat[1, i, j] == 0 and soil.mat[1].max() > 0
    assert soil.world_digest(0) == before_sand and coupling.isolation_checks == 1
    # the host's geometry moved too: a rock box of the new tile is in environment 1's model
    m = host.models[1]
    centres = {tuple(np.round(m.geom_pos[g][:2], 6)) for g in range(m.ngeom)}
    assert tuple(np.round(new.origin + [r.cx, r.cy], 6)) in centres


def test_evaluation_resets_change_tiles_and_count_isolation_checks(tmp_path):
    from softtrack.eval.evaluate import run_evaluation

    res = run_evaluation(EvaluateConfig(soil=SoilConfig(backend="surrogate"), families=("mud",), duration=10.0,
                                        out=tmp_path / "e",
                                        obs_noise=False), progress=False)
    recs = [json.loads(x) for x in (tmp_path / "e" / "placements.jsonl").read_text().splitlines()]
    by_env = {}
    for r in recs:
        by_env.setdefault(r["env"], []).append(r["tile"])
    assert any(len(set(t)) > 1 for t in by_env.values()), by_env  # resets moved to other tiles
    receipt = json.loads((tmp_path / "e" / "receipt.json").read_text())
    resets = len(recs)  # every reset, the first ones included, hashes the other worlds
    assert len(recs) > len(by_env) and receipt["isolation"]["checks"] == resets
    assert receipt["isolation"]["worlds_compared"] == resets * (len(by_env) - 1)
    assert res["isolation"] == receipt["isolation"]


def test_a_reset_that_touches_another_world_stops_the_run():
    _, _, _, host, coupling = setup("surrogate", ("sand", "mud"))
    soil = coupling.soil
    real_reset = soil.reset

    def leaky_reset(ids):
        real_reset(ids)
        soil.height[0, 5, 5] -= 0.01  # a bug that writes into world 0 while resetting world 1

    soil.reset = leaky_reset
    with pytest.raises(CouplingError, match="material world of env 0 changed during the reset of env 1"):
        coupling.reset(1)


def test_mpm_move_to_a_rock_tile_rebuilds_and_keeps_the_other_world():
    _, _, placer, host, coupling = setup("mpm", ("sand", "mixed_rocks"))
    soil = coupling.soil
    host.step(np.zeros((2, 29)))
    kept = soil.world_digest(0)
    n_sand = soil.particle_counts[0]
    other = next(t for t in placer.terrain.tiles_of("mixed_rocks") if t.index != host.tile_keys[1])
    move_to_tile(host, coupling, 1, other, 0.06)
    assert soil.rebuilds == 1 and soil.world_digest(0) == kept and soil.particle_counts[0] == n_sand
    # the moved world holds the new tile's particles: none inside its rocks
    a, b = soil.world_particles[1]
    pts = soil.state.particle_q.numpy()[a:b][:, :2]
    for r in other.rocks:
        assert not r.contains_xy(pts).any()
    # a sand tile of the same layout only moves the offset
    sand = next(t for t in placer.terrain.tiles_of("sand") if t.index != host.tile_keys[0])
    move_to_tile(host, coupling, 0, sand, 0.06)
    assert soil.rebuilds == 1 and np.allclose(soil.offset[0, :2], sand.origin)
    host.step(np.zeros((2, 29)))  # still steps
    assert coupling.isolation_checks == 2
