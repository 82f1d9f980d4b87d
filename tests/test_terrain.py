"""Terrain: map, rocks, depth helper, particle layout and placement against the report's numbers."""

import json
import math

import numpy as np
import pytest

from conftest import run_main
from softtrack.terrain import families as F
from softtrack.terrain import geometry as G
from softtrack.terrain.map import TILES_PER_LEVEL, build_map, rock_top_max
from softtrack.terrain.placement import (
    PlacementConfig,
    Placer,
    TileAllocator,
    lookahead_path,
    place,
    rock_clearance,
    walkable_margin,
)


@pytest.fixture(scope="module")
def terrain():
    return build_map(0)


def test_map_geometry(terrain):
    assert len(terrain.tiles) == G.TILE_GRID ** 2 == 256
    assert G.map_span_m() == pytest.approx(167.5)
    t0, t1 = terrain.tiles[0], terrain.tiles[1]
    assert np.allclose(t1.origin - t0.origin, [G.TILE_PITCH_M, 0])
    assert np.allclose(t0.walkable_hi - t0.walkable_lo, [10, 10])
    hi = max(t.walkable_hi[0] for t in terrain.tiles) - min(t.walkable_lo[0] for t in terrain.tiles)
    assert hi == pytest.approx(167.5)
    assert terrain.level_counts() == {0: 64, 1: 64, 2: 64, 3: 64} and TILES_PER_LEVEL == 64
    assert (G.PATCH_X[1] - G.PATCH_X[0], G.PATCH_Y[1] - G.PATCH_Y[0]) == pytest.approx((2.2, 2.4))


def test_fifteen_combinations_and_levels():
    combos = F.all_combinations()
    assert len(combos) == 15 and len(set(combos)) == 15
    levels = {F.combination_level(c) for c in combos}
    assert levels == {0, 1, 2, 3}
    assert F.combination_level(frozenset({"ground"})) == 0
    assert F.combination_level(frozenset({"sand", "mud", "rock"})) == 3
    assert F.combination_level(frozenset({"sand", "mud"})) == 2
    assert F.combination_level(frozenset({"mud"})) == 1


def test_families(terrain):
    assert F.TRAINING_FAMILIES == ("ground", "sand", "mud", "sand_mud")
    assert F.EVALUATION_FAMILIES == ("ground", "sand", "mud", "mixed_rocks")
    for fam in F.FAMILIES:
        tiles = terrain.tiles_of(fam)
        assert tiles and all(t.combination == F.FAMILY_COMBINATION[fam] for t in tiles)
    mixed = terrain.tiles_of("mixed_rocks")[0]
    assert [s.material for s in mixed.strips] == ["sand", "mud"] and mixed.rocks
    assert not terrain.tiles_of("sand_mud")[0].rocks  # the training mixed slot has no rocks
    with pytest.raises(F.UnknownFamilyError):
        terrain.tiles_of("lava")


def test_strips_are_adjacent_and_cover_the_patch(terrain):
    for t in terrain.tiles:
        xs = [(s.x0, s.x1) for s in t.strips]
        assert xs[0][0] == G.PATCH_X[0] and xs[-1][1] == G.PATCH_X[1]
        assert all(a[1] == b[0] for a, b in zip(xs, xs[1:]))


def test_rocks(terrain):
    rock_tiles = [t for t in terrain.tiles if "rock" in t.combination]
    assert rock_tiles
    for t in rock_tiles:
        assert len(t.rocks) == 2 + t.level
        for r in t.rocks:
            assert 0.60 <= r.cx <= 2.15 and -0.45 <= r.cy <= 1.45
            assert 0.06 <= r.hx <= 0.14 and 0.06 <= r.hy <= 0.14
            assert 0.025 <= r.top <= rock_top_max(t.level) and r.base == -0.14
    lv3 = [t for t in rock_tiles if t.level == 3]
    assert all(len(t.rocks) == 5 for t in lv3) and rock_top_max(3) == pytest.approx(0.115)
    assert all(not t.rocks for t in terrain.tiles if "rock" not in t.combination)


def test_map_determinism():
    a, b, c = build_map(7), build_map(7), build_map(8)
    assert a.digest == b.digest and a.digest != c.digest


def test_depth_helper():
    for d in (0.02, 0.06, 0.14):
        bed = G.bed_for_depth(d)
        assert bed.top_z == 0.0 and bed.bottom_z == pytest.approx(-d) and bed.box_bottom_z == -0.20
    for bad in (0.01, 0.2, float("nan"), -0.05):
        with pytest.raises(G.DepthError, match="outside"):
            G.bed_for_depth(bad)
    with pytest.raises(G.DepthError, match="water"):
        G.bed_for_depth(0.1, water=True)
    with pytest.raises(G.DepthError, match="layered"):
        G.bed_for_depth(0.1, layers=["sand", "mud"])


@pytest.mark.parametrize("depth,count,layers", [(0.14, 792_000, 15), (0.06, 316_800, 6), (0.02, 105_600, 2)])
def test_single_soil_particle_counts(terrain, depth, count, layers):
    tile = terrain.tiles_of("sand")[0]
    (s,) = G.particle_layout(tile.strips, tile.rocks, G.bed_for_depth(depth), voxel=0.02)
    assert s.count == count and s.per_axis[2] == layers
    for (lo, hi), n, d in zip(s.bounds, s.per_axis, s.spacing):
        assert d == (hi - lo) / n and n == math.ceil((hi - lo) / 0.01)
    assert s.radius == pytest.approx(np.cbrt(np.prod(s.spacing)) / 2)
    assert (2 * s.radius) ** 3 == pytest.approx(np.prod(s.spacing))


@pytest.mark.parametrize("depth,count", [(0.14, 795_600), (0.06, 318_240), (0.02, 106_080)])
def test_sand_mud_strip_counts(depth, count):
    bed = G.bed_for_depth(depth)
    # the default: the report's counts (one more particle column than a single soil, the boundary
    # off the h/2 grid), on the map's own sand+mud tiles as well
    default = G.particle_layout(G.strips_for(("sand", "mud")), (), bed, 0.02)
    assert sum(s.count for s in default) == count
    assert sum(s.per_axis[0] for s in default) == 221
    tile = build_map(0).tiles_of("sand_mud")[0]
    assert sum(s.count for s in G.particle_layout(tile.strips, tile.rocks, bed, 0.02)) == count
    # other layouts stay selectable: the on-grid boundary gives the single-soil count
    mid = G.particle_layout(G.strips_for(("sand", "mud"), boundaries=(0.5,)), (), bed, 0.02)
    assert sum(s.count for s in mid) == {0.14: 792_000, 0.06: 316_800, 0.02: 105_600}[depth]


def test_particles_inside_rocks_are_omitted(terrain):
    tile = terrain.tiles_of("mixed_rocks")[0]
    layout = G.particle_layout(tile.strips, tile.rocks, G.bed_for_depth(0.06), 0.04)
    for s in layout:
        pts = s.positions()
        inside = np.zeros(len(pts), bool)
        for r in tile.rocks:
            inside |= r.contains_xy(pts[:, :2])
        assert s.omitted_in_rocks == inside.sum() and s.count == s.grid_count - inside.sum()
    assert sum(s.omitted_in_rocks for s in layout) > 0


def test_placement_over_1000_resets(terrain, embedded_clip):
    """Exclusive tiles among active robots; every accepted candidate keeps 0.30 m; fallbacks counted."""
    from softtrack.motion.library import sample_start_frame, window_set

    clips = window_set("dev", embedded_clip)
    fams = ["ground", "sand", "mud", "sand_mud", "mixed_rocks"]
    envs = [(f, c) for f in fams for c in clips]  # 15 active robots
    placer = Placer(terrain, seed=3)
    rng = np.random.default_rng(11)
    held = {}
    fallbacks = 0
    for k in range(1000):
        e = int(rng.integers(len(envs)))
        fam, clip = envs[e]
        start = sample_start_frame(rng, clip.duration, clip.fps)
        dxy, tile, rec = placer(e, fam, clip.root_pos[:, :2], start, clip.fps)
        held[e] = tile.index
        assert len(set(held.values())) == len(held), "two active robots share a tile"
        assert tile.combination == F.FAMILY_COMBINATION[fam]
        path = lookahead_path(clip.root_pos[:, :2], start, clip.fps) + dxy - tile.origin
        assert rec["lookahead_samples"] == len(path) == 101
        if rec["fallback"]:
            fallbacks += 1
            assert np.allclose(path[0], (-1.0, 0.5))
        else:
            rel = path - path[0]
            assert walkable_margin(path[:1], rel)[0] >= 0.30 - 1e-9
            if tile.rocks:
                assert rock_clearance(tile, path[:1], rel, np.inf)[0] >= 0.30 - 1e-9
    print(f"fallback fraction over 1000 resets: {fallbacks / 1000:.3f}")
    assert fallbacks / 1000 < 0.5


def test_allocator_refuses_when_full(terrain):
    alloc = TileAllocator(terrain)
    rng = np.random.default_rng(0)
    n = len(terrain.tiles_of("sand_mud"))
    for e in range(n):
        alloc.acquire(e, "sand_mud", rng)
    from softtrack.terrain.placement import NoFreeTileError
    with pytest.raises(NoFreeTileError):
        alloc.acquire(n, "sand_mud", rng)
    alloc.acquire(0, "sand_mud", rng)  # re-acquiring releases its own tile first


def test_placement_prefers_soil(terrain, embedded_clip):
    from softtrack.motion.library import window_set

    clip = window_set("dev", embedded_clip)[0]
    tile = terrain.tiles_of("sand")[0]
    rec = place(tile, lookahead_path(clip.root_pos[:, :2], 0, clip.fps), np.random.default_rng(0))
    assert rec["soil_occupancy"] == 1.0 and rec["initial_soil_samples"] == 101 and not rec["fallback"]
    # a path that cannot fit anywhere with clearance falls back to the start pad
    long_path = np.stack([np.linspace(0, 12, 101), np.zeros(101)], axis=1)
    assert place(tile, long_path, np.random.default_rng(0), PlacementConfig())["fallback"]


def test_translation_preserves_motion(embedded_clip):
    w = embedded_clip.window(30.0, 2.0)
    moved = w.translated(np.array([5.0, -3.0]))
    assert np.allclose(moved.body_pos_w - w.body_pos_w, [5.0, -3.0, 0.0])
    assert np.array_equal(moved.body_quat_w, w.body_quat_w) and np.array_equal(moved.body_lin_vel_w, w.body_lin_vel_w)
    assert np.array_equal(moved.joint_pos, w.joint_pos)


def test_tile_boundary_ends_an_episode(teacher, embedded_clip):
    """A tile whose walkable bounds sit just ahead of the robot: the episode fails by tile_boundary."""
    from types import SimpleNamespace

    from softtrack.env.reference import EnvTask
    from softtrack.eval.policies import TeacherPolicy
    from softtrack.eval.rollout import TrackingRunner

    clip = embedded_clip.window(106.0, 5.0)  # dev0: moves ~0.7 m/s
    start = clip.root_pos[0, :2]

    def tight_placer(env, family, root_xy, start_frame, fps):
        tile = SimpleNamespace(walkable_lo=start - 0.3, walkable_hi=start + 0.3)
        return np.zeros(2), tile, {}

    r = TrackingRunner([EnvTask("ground", clip)], TeacherPolicy(teacher), placer=tight_placer)
    r.run(2.0)
    s = r.stats[0].summary()
    assert s["task_failures"] >= 1 and s["failures_by_criterion"]["tile_boundary"] >= 1


@pytest.mark.parametrize("family", ["sand", "sand_mud", "mud", "mixed_rocks", "ground"])
def test_terrain_json(family, capsys):
    code, out, err = run_main(capsys, "terrain", "--family", family, "--depth", "0.14", "--voxel", "0.02", "--json")
    assert code == 0, err
    d = json.loads(out)
    for k in ("particles_per_axis", "particle_count", "particle_radius_m", "particle_spacing_m", "strips", "rocks",
              "patch_bounds_local_m", "walkable_bounds_local_m"):
        assert k in d
    if family == "sand":
        assert d["particle_count"] == 792_000 and d["particles_per_axis"] == {"sand": [220, 240, 15]}
    if family == "ground":
        assert d["particle_count"] == 0
    if family == "mixed_rocks":
        assert len(d["rocks"]) == 5 and d["particle_count"] < 792_000


def test_terrain_pictures_and_bad_depth(tmp_path, capsys):
    code, _, err = run_main(capsys, "terrain", "--out", str(tmp_path))
    assert code == 0, err
    names = sorted(p.name for p in tmp_path.glob("*.png"))
    assert "terrain_map.png" in names and all(f"tile_{f}.png" in names for f in F.FAMILIES)
    code, _, err = run_main(capsys, "terrain", "--depth", "0.2")
    assert code == 2 and "outside [0.02, 0.14]" in err
