"""The fast soil surrogate: load/unload, footprint memory, rate dependence, determinism, batching."""

import json

import numpy as np
import pytest

from conftest import run_main
from softtrack.soil.backend import ColliderBody, ColliderShape, LinkStates, WorldSpec
from softtrack.soil.surrogate import SurrogateConfig, SurrogateSoil
from softtrack.terrain.geometry import Strip, bed_for_depth

# a horizontal 1 cm capsule 16 cm long (like one G1 sole capsule), axis along x
CAPSULE = ColliderBody("capsule", (ColliderShape("capsule", (0, 0, 0), (0.7071068, 0, 0.7071068, 0), (0.01, 0.08)),),
                       1.0, (0, 0, 0), (1e-3,) * 3, (1, 0, 0, 0))


def world(material, depth=0.14):
    return WorldSpec(origin_xy=np.zeros(2), strips=(Strip(material, -0.3, 0.3),), rocks=(), bed=bed_for_depth(depth),
                     patch_x=(-0.3, 0.3), patch_y=(-0.3, 0.3))


def links(xyz):
    xyz = np.atleast_2d(xyz)
    n = len(xyz)
    return LinkStates(pos=xyz[:, None], quat=np.tile([1.0, 0, 0, 0], (n, 1, 1)), com_vel=np.zeros((n, 1, 3)),
                      ang_vel=np.zeros((n, 1, 3)))


def press(soil, zs, x=0.0):
    """Drive the capsule bottom through the heights zs; returns the vertical force per step."""
    return np.array([soil.step(links([x, 0.0, z + 0.01]))[0, 0, 2] for z in zs])


@pytest.mark.parametrize("material", ["sand", "mud"])
def test_force_rises_with_depth_and_unloads_stiffly(material):
    soil = SurrogateSoil([world(material)], [CAPSULE])
    down = np.linspace(0.005, -0.06, 66)
    F = press(soil, down)
    at = {d: F[np.argmin(np.abs(down + d))] for d in (0.01, 0.03, 0.05)}
    assert 0 < at[0.01] < at[0.03] < at[0.05]
    up = press(soil, np.linspace(-0.06, 0.01, 71))
    assert up[5] < 0.5 * F[-1]  # unloading falls far faster than loading rose (stiffer branch)


def test_the_floor_term_stiffens_a_thin_layer_as_the_slab_method_says():
    """The yield pressure times 1 + L_f / (layer left under the point): on a 6 cm bed with L_f = 2 cm the
    loading force at 2 cm and 4 cm sinkage is (1 + 2/4) and (1 + 2/2) times the force without the term
    (the capsule's bottom is 4 and 2 cm above the floor); on a 14 cm bed at 2 cm sinkage 1 + 2/12; and
    L_f = 0 gives the same force bit for bit as a material without the field."""
    from dataclasses import replace

    from softtrack.soil.surrogate import HANDSET_MATERIALS

    def loaded(depth, L, kernel="numpy"):
        soil = SurrogateSoil([world("sand", depth)], [CAPSULE], SurrogateConfig(kernel=kernel))
        soil.set_materials({"sand": replace(HANDSET_MATERIALS["sand"], floor_length=L)})
        down = np.linspace(0.0, -0.04, 41)  # 1 mm per tick: always on the yield curve
        F = press(soil, down)
        return {d: F[np.argmin(np.abs(down + d))] for d in (0.02, 0.04)}

    thin, plain = loaded(0.06, 0.02), loaded(0.06, 0.0)
    assert thin[0.02] / plain[0.02] == pytest.approx(1.5, rel=1e-9)
    assert thin[0.04] / plain[0.04] == pytest.approx(2.0, rel=1e-9)
    assert loaded(0.14, 0.02)[0.02] / loaded(0.14, 0.0)[0.02] == pytest.approx(1 + 2 / 12, rel=1e-9)
    soil = SurrogateSoil([world("sand", 0.06)], [CAPSULE], SurrogateConfig(kernel="numpy"))
    soil.set_materials({"sand": HANDSET_MATERIALS["sand"]})
    assert press(soil, np.linspace(0.0, -0.04, 41))[-1] == plain[0.04]
    assert loaded(0.06, 0.02, "warp")[0.04] == pytest.approx(thin[0.04], rel=1e-12)


def test_footprint_persists_after_unloading():
    soil = SurrogateSoil([world("sand")], [CAPSULE])
    press(soil, np.linspace(0.005, -0.04, 46))
    press(soil, np.linspace(-0.04, 0.05, 46))
    assert soil.height[0].min() < -0.035  # the print stays
    # pressing into the same print again meets no resistance until the old depth
    F = press(soil, np.linspace(0.01, -0.03, 41))
    assert np.abs(F[:30]).max() < 1.0


def _drag_force(material, speed):
    soil = SurrogateSoil([world(material)], [CAPSULE])
    press(soil, np.linspace(0.005, -0.02, 26))
    xs = np.arange(0.0, 0.06, speed * soil.dt)  # the same 6 cm of travel at either speed
    F = np.array([soil.step(links([x, 0.0, -0.02 + 0.01]))[0, 0, 0] for x in xs])
    return np.abs(F[xs > 0.03]).mean()  # the second half of the travel


def test_shear_relaxation_lets_the_pressure_under_a_sliding_sole_fall_over_its_slip_length():
    """A capsule pressed 4 cm into sand and then slid sideways at constant depth: without relaxation the
    vertical force stays; with relax_K = 1 cm it falls to about exp(-1) after 1 cm of slip (the pressure
    is read one tick after the surface moves), and a vertical press alone is unchanged."""
    from dataclasses import replace

    from softtrack.soil.surrogate import HANDSET_MATERIALS

    def run(relax_K):
        soil = SurrogateSoil([world("sand")], [CAPSULE], SurrogateConfig(kernel="numpy"))
        soil.set_materials({"sand": replace(HANDSET_MATERIALS["sand"], relax_K=relax_K)})
        down = press(soil, np.linspace(0.005, -0.04, 46))
        xs = np.arange(1, 21) * 0.001  # 2 cm at 0.2 m/s
        fz = np.array([soil.step(links([x, 0.0, -0.04 + 0.01]))[0, 0, 2] for x in xs])
        return down, fz

    down0, kept = run(0.0)
    down1, relaxed = run(0.01)
    np.testing.assert_array_equal(down0, down1)  # no slip, no relaxation
    assert kept[-1] == pytest.approx(kept[0], rel=0.05)
    ratio = relaxed[10] / kept[10]  # after 1.0 cm of slip (10 ticks of 1 mm)
    assert 0.25 < ratio < 0.5, ratio
    assert relaxed[-1] < relaxed[10] < relaxed[0]


def test_mud_resistance_rises_with_speed_sand_much_less():
    mud = _drag_force("mud", 0.5) / _drag_force("mud", 0.05)
    sand = _drag_force("sand", 0.5) / _drag_force("sand", 0.05)
    assert mud > 2.0, mud
    assert sand < 1.5, sand


def test_deterministic_and_finite():
    runs = []
    for _ in range(2):
        soil = SurrogateSoil([world("mud")], [CAPSULE])
        runs.append(press(soil, np.linspace(0.01, -0.05, 30)))
        assert soil.particles_finite()
    assert np.array_equal(runs[0], runs[1]) and np.isfinite(runs[0]).all()


def test_one_env_equals_the_same_env_in_a_batch():
    lone = SurrogateSoil([world("sand")], [CAPSULE])
    batch = SurrogateSoil([world("sand"), world("mud"), world("sand")], [CAPSULE])
    zs = np.linspace(0.01, -0.04, 30)
    a = press(lone, zs)
    b = []
    for z in zs:
        W = batch.step(links([[0, 0, z + 0.01], [0.05, 0.02, z], [0.1, 0.0, 0.5]]))
        b.append(W[0, 0, 2])
    assert np.array_equal(a, np.array(b))


def test_reset_restores_one_env_only():
    soil = SurrogateSoil([world("sand"), world("sand")], [CAPSULE])
    for z in np.linspace(0.01, -0.04, 20):
        soil.step(links([[0, 0, z + 0.01], [0, 0, z + 0.01]]))
    other = soil.world_digest(1)
    soil.reset([0])
    assert soil.height[0].max() == 0 and soil.height[0].min() == 0 and soil.world_digest(1) == other


def test_evaluate_with_surrogate(tmp_path, capsys):
    out = tmp_path / "s"
    code, _, err = run_main(capsys, "evaluate", "--soil", "surrogate", "--families", "sand", "mud", "--clips", "dev",
                            "--duration", "1", "--out", str(out))
    assert code == 0, err[-1500:]
    r = json.loads((out / "evaluation.json").read_text())
    assert r["soil_backend"] == "surrogate"
    for fam in ("sand", "mud"):
        assert r["families"][fam]["soil_contact_s"] > 0.5
    assert r["soil"]["materials"]["mud"]["viscosity"] > 0


def test_shipped_fitted_preset_loads_and_is_labelled_with_its_misses():
    from softtrack.probes.calibrate import bar_verdict
    from softtrack.soil.surrogate import load_materials

    mats, info = load_materials("cpu_voxel0.04")
    assert set(mats) == {"sand", "mud"} and info["fitted_to"]["voxel_m"] == 0.04
    # its label is the bar rule applied to its own recorded errors: it misses, so it is not "calibrated"
    verdict = bar_verdict(info["errors"])
    assert info["calibrated"] is False and verdict["calibrated"] is False
    assert info["bar_misses"] == verdict["bar_misses"] and len(info["bar_misses"]) == 12
    assert "NOT calibrated" in info["label"]
    passing = {"sand": {"errors": {"0.14": {"heldout": {"rms_relative_force_error": 0.19, "sinkage_error_m": 0.009}}}}}
    assert bar_verdict(passing)["calibrated"] is True
    for m in ("sand", "mud"):
        for depth, e in info["errors"][m]["errors"].items():
            assert np.isfinite(e["heldout"]["rms_relative_force_error"])
    soil = SurrogateSoil([world("sand")], [CAPSULE], SurrogateConfig(preset="cpu_voxel0.04"))
    F = press(soil, np.linspace(0.005, -0.04, 46))
    assert np.isfinite(F).all() and F[-1] > 0
    with pytest.raises(ValueError, match="unknown surrogate preset"):
        load_materials("nope")


def test_both_soils_satisfy_the_backend_protocol():
    from softtrack.soil.backend import SoilBackend
    from softtrack.soil.mpm import MPMSoil, cpu_profile

    sur = SurrogateSoil([world("sand")], [CAPSULE])
    mpm = MPMSoil([world("sand", depth=0.06)], [CAPSULE], cpu_profile(0.08))
    for soil in (sur, mpm):
        assert isinstance(soil, SoilBackend), type(soil)
        W = soil.step(links([0.0, 0.0, 0.02]))
        assert W.shape == (1, 1, 6) and soil.contact_force().shape == (1, 1)
        assert isinstance(soil.describe(), dict) and len(soil.world_digest(0)) == 64


@pytest.mark.parametrize("relax_K,floor_length", [(0.0, 0.0), (0.01, 0.0), (0.01, 0.02)])
def test_warp_kernel_matches_the_numpy_reference_on_the_g1_colliders(relax_K, floor_length):
    """The default Warp kernel and the NumPy implementation: same wrenches and heightfields over a
    pressing, sliding, lifting trajectory of all 14 G1 collision links on three rock tiles, with a
    selective reset in the middle; with and without shear relaxation and the floor term."""
    from dataclasses import replace

    from softtrack.host.scene import build_model
    from softtrack.soil.coupling import collider_bodies_from_mujoco
    from softtrack.soil.surrogate import HANDSET_MATERIALS
    from softtrack.terrain.map import build_map

    model, _ = build_model()
    bodies = collider_bodies_from_mujoco(model)
    tiles = build_map(0).tiles_of("mixed_rocks")[:3]
    worlds = [WorldSpec(origin_xy=t.origin, strips=t.strips, rocks=t.rocks, bed=bed_for_depth(0.14)) for t in tiles]
    ref = SurrogateSoil(worlds, bodies, SurrogateConfig(kernel="numpy"))
    fast = SurrogateSoil(worlds, bodies, SurrogateConfig(kernel="warp"))
    mats = {k: replace(v, relax_K=relax_K, floor_length=floor_length) for k, v in HANDSET_MATERIALS.items()}
    ref.set_materials(mats)
    fast.set_materials(mats)
    rng = np.random.default_rng(0)
    B = len(bodies)
    base = np.stack([[t.origin[0] + 1.2, t.origin[1] + 0.5, 0.0] for t in tiles])
    worst, flowed = 0.0, 0.0
    for k in range(120):
        pos = base[:, None] + np.array([0.003 * k, 0.0, 0.05 - 0.12 * np.sin(k / 25.0) ** 2]) \
            + 0.02 * rng.normal(size=(3, B, 3))
        q = np.array([1.0, 0, 0, 0]) + 0.05 * rng.normal(size=(3, B, 4))
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        L = LinkStates(pos=pos, quat=q, com_vel=np.zeros((3, B, 3)), ang_vel=np.zeros((3, B, 3)))
        Wr, Wf = ref.step(L), fast.step(L)
        worst = max(worst, np.abs(Wr - Wf).max() / (np.abs(Wr).max() + 1e-9))
        if k == 60:
            ref.reset([1])
            fast.reset([1])
    flowed = float((ref.surface0 - ref.height).max())
    assert flowed > 0.01  # the trajectory really deformed the soil
    assert worst < 1e-10
    assert fast._warp._fast is not None  # on the CPU the launch replays with its packed arguments (the fast path)
    np.testing.assert_allclose(fast.height, ref.height, atol=1e-12)
    np.testing.assert_allclose(fast.shear_j, ref.shear_j, atol=1e-12)
