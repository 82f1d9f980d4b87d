"""Newton implicit MPM soil at a coarse voxel on small beds: real engine, CPU-sized."""

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import run_main
from softtrack.soil import materials as Mat
from softtrack.soil.backend import ColliderBody, ColliderShape, LinkStates, WorldSpec
from softtrack.soil.mpm import MPMSoil, cpu_profile
from softtrack.soil.wrenches import CouplingError
from softtrack.terrain.geometry import Strip, bed_for_depth

DT = 0.005


def box_body(mass, hx=0.1, hz=0.05):
    inertia = mass / 12 * np.array([4 * hx * hx + 4 * hz * hz] * 2 + [8 * hx * hx])
    return ColliderBody("box", (ColliderShape("box", (0, 0, 0), (1, 0, 0, 0), (hx, hx, hz)),), mass, (0, 0, 0),
                        tuple(inertia), (1, 0, 0, 0))


def small_world(material="sand", depth=0.14, origin=(0.0, 0.0)):
    return WorldSpec(origin_xy=np.array(origin), strips=(Strip(material, -0.3, 0.3),), rocks=(),
                     bed=bed_for_depth(depth), patch_x=(-0.3, 0.3), patch_y=(-0.3, 0.3))


def drop_boxes(soil, masses, steps, z0=0.052, lift_after=None, origins=None, boxes=None):
    """Rotation-locked boxes under gravity and the material force; returns heights and forces per tick.
    ``boxes``: a dict the boxes' heights, speeds and forces start from and are left in (to go on later)."""
    n = len(masses)
    masses = np.asarray(masses, float)
    off = np.zeros((n, 3)) if origins is None else np.c_[origins, np.zeros(n)]
    if boxes is not None and "z" in boxes:
        z, vz, F = boxes["z"], boxes["vz"], boxes["F"]
    else:
        z, vz, F = np.full(n, z0), np.zeros(n), np.zeros(n)
    zs, Fs = [], []
    for k in range(steps):
        vz += DT * (F / masses - 9.81)
        z += DT * vz
        links = LinkStates(pos=(off + np.c_[np.zeros((n, 2)), z])[:, None], quat=np.tile([1.0, 0, 0, 0], (n, 1, 1)),
                           com_vel=np.c_[np.zeros((n, 2)), vz][:, None], ang_vel=np.zeros((n, 1, 3)))
        W = soil.step(links, collider_mass=masses[:, None])
        F = W[:, 0, 2]
        zs.append(z.copy())
        Fs.append(W[:, 0].copy())
    if boxes is not None:
        boxes.update(z=z.copy(), vz=vz.copy(), F=F.copy())
    return np.array(zs), np.array(Fs)


@pytest.fixture(scope="module")
def two_boxes():
    soil = MPMSoil([small_world(), small_world()], [box_body(10.0)], cpu_profile(0.05))
    zs, Fs = drop_boxes(soil, [10.0, 30.0], 160)
    return soil, zs, Fs


@pytest.mark.long
def test_resting_box_force_equals_weight(two_boxes):
    soil, zs, Fs = two_boxes
    settled = Fs[-40:, :, 2].mean(axis=0)
    weight = np.array([10.0, 30.0]) * 9.81
    assert np.all(np.abs(settled - weight) <= 0.10 * weight), (settled, weight)
    assert np.all(np.isfinite(Fs)) and soil.particles_finite()


def test_heavier_box_sinks_deeper(two_boxes):
    _, zs, _ = two_boxes
    assert zs[-1, 1] < zs[-1, 0]


def test_material_readback_marks_explicit_and_defaults(two_boxes):
    soil, _, _ = two_boxes
    d = soil.describe()
    sand = d["materials"]["sand"]
    assert sand["friction"] == {"value": 0.75, "source": "explicit"}
    assert sand["yield_pressure"]["source"] == "newton default" and sand["yield_pressure"]["value"] > 1e14
    assert sand["density"]["value"] == pytest.approx(1600.0, rel=1e-5)
    assert d["config"]["max_iterations"] == 50 and d["config"]["tolerance"] == 1e-4
    assert d["config"]["strain_basis"] == "P0" and d["config"]["collider_basis"] == "S2"
    json.dumps(d)  # JSON-ready


def test_mud_preset_reads_back():
    soil = MPMSoil([small_world("mud", depth=0.06)], [box_body(5.0)], cpu_profile(0.08))
    mud = soil.describe()["materials"]["mud"]
    for k, v in Mat.MUD.explicit.items():
        assert mud[k]["source"] == "explicit" and mud[k]["value"] == pytest.approx(v, rel=1e-6), k
    assert mud["density"]["value"] == pytest.approx(1500.0, rel=1e-5)
    with pytest.raises(Mat.UnknownMaterialError):
        Mat.material("clay")


@pytest.mark.long
def test_one_world_alone_equals_the_same_world_in_a_batch():
    origins = np.array([[k * 10.5, 0.0] for k in range(4)])
    alone = MPMSoil([small_world()], [box_body(20.0)], cpu_profile(0.08))
    _, F1 = drop_boxes(alone, [20.0], 40)
    same = MPMSoil([small_world(origin=o) for o in origins], [box_body(20.0)], cpu_profile(0.08))
    _, F4 = drop_boxes(same, [20.0] * 4, 40, origins=origins)
    for e in range(4):  # worlds at different tiles, one solve: the same numbers as alone
        assert np.allclose(F4[:, e], F1[:, 0], rtol=1e-5, atol=1e-4), e
    # with different neighbours the shared solve's convergence test (tolerance 1e-4 over all worlds)
    # ends at another iteration, so a world agrees with its lone run only to that tolerance's effect
    mixed = MPMSoil([small_world(origin=o) for o in origins], [box_body(20.0)], cpu_profile(0.08))
    _, Fm = drop_boxes(mixed, [20.0, 5.0, 40.0, 20.0], 40, origins=origins)
    assert np.allclose(Fm[:10, 0], F1[:10, 0], rtol=1e-4, atol=1e-3)
    assert np.abs(Fm[-10:, 0, 2].mean() - F1[-10:, 0, 2].mean()) < 0.05 * 20.0 * 9.81


def test_per_world_solves_give_a_world_the_same_numbers_whatever_runs_beside_it():
    """--mpm.solve per-world: a sand world beside neighbours carrying other loads steps exactly as it does alone; in
    the joint solve the same world's force differs by up to 23 N within 30 ticks (its shared tolerance: the
    mutation, make_mpm_soil always joint, fails here). A reset of a neighbour and a snapshot restored into a fresh
    soil keep that."""
    import copy
    from dataclasses import replace

    from softtrack.soil.mpm import make_mpm_soil

    cfg = replace(cpu_profile(0.08), solve="per-world")
    worlds = [small_world(), small_world(), small_world("mud")]
    masses = [20.0, 5.0, 40.0]
    alone = make_mpm_soil([small_world()], [box_body(20.0)], cfg)
    _, F1 = drop_boxes(alone, [20.0], 30)
    beside, boxes = make_mpm_soil(worlds, [box_body(20.0)], cfg), {}
    _, F3 = drop_boxes(beside, masses, 20, boxes=boxes)
    beside.reset([2])
    fresh = make_mpm_soil(worlds, [box_body(20.0)], cfg)
    fresh.restore(beside.snapshot())
    _, F3b = drop_boxes(fresh, masses, 10, boxes=copy.deepcopy(boxes))
    _, F3a = drop_boxes(beside, masses, 10, boxes=boxes)
    assert np.array_equal(np.concatenate([F3[:, 0], F3a[:, 0]]), F1[:, 0])
    assert np.array_equal(F3a, F3b)
    d = beside.describe()
    assert d["solve"] == "per-world" and beside.wrench.shape == (3, 1, 6)
    assert set(d["materials"]) == {"sand", "mud"}  # every world's read-back, not the first world's
    assert sum(m["particles"] for m in d["materials"].values()) == sum(beside.particle_counts)


def test_selective_reset_leaves_other_worlds_unchanged():
    soil = MPMSoil([small_world() for _ in range(3)], [box_body(20.0)], cpu_profile(0.08))
    drop_boxes(soil, [20.0] * 3, 20)
    before = [soil.world_digest(e) for e in range(3)]
    initial = soil.initial_q[slice(*soil.world_particles[1])]
    soil.reset([1])
    after = [soil.world_digest(e) for e in range(3)]
    assert after[0] == before[0] and after[2] == before[2] and after[1] != before[1]
    assert np.array_equal(soil.state.particle_q.numpy()[slice(*soil.world_particles[1])], initial)
    assert np.all(soil.wrench[1] == 0) and np.any(soil.wrench[0] != 0)


def test_a_snapshot_restored_into_a_fresh_soil_goes_on_exactly():
    """The resume point of an MPM run: particles, the solver's stress and collider-impulse warm starts and the
    colliders' last poses. A fresh soil restored from the snapshot (through pickle, as resume.pkl) steps on byte
    for byte; restored without the warm starts it does not (the mutation this test guards against)."""
    import copy
    import pickle

    masses = [10.0, 30.0]
    make = lambda: MPMSoil([small_world(), small_world("mud")], [box_body(10.0)], cpu_profile(0.08))  # noqa: E731
    soil, boxes = make(), {}
    drop_boxes(soil, masses, 20, boxes=boxes)
    snap, at = pickle.loads(pickle.dumps(soil.snapshot())), copy.deepcopy(boxes)
    _, F_on = drop_boxes(soil, masses, 20, boxes=boxes)
    fresh = make()
    fresh.restore(snap)
    _, F_resumed = drop_boxes(fresh, masses, 20, boxes=copy.deepcopy(at))
    assert np.array_equal(F_on, F_resumed)
    assert fresh.world_digests([0, 1]) == soil.world_digests([0, 1]) and fresh.tick == soil.tick
    cold = make()
    cold.restore({**snap, "arrays": {k: v for k, v in snap["arrays"].items() if not k.startswith("warm.")}})
    _, F_cold = drop_boxes(cold, masses, 20, boxes=copy.deepcopy(at))
    assert not np.array_equal(F_on, F_cold)
    from dataclasses import replace

    gimp = MPMSoil([small_world()], [box_body(10.0)], replace(cpu_profile(0.08), integration_scheme="gimp"))
    with pytest.raises(NotImplementedError, match="GIMP"):
        gimp.snapshot()
    dense = MPMSoil([small_world()], [box_body(10.0)], replace(cpu_profile(0.08), grid_type="dense"))
    with pytest.raises(NotImplementedError, match="dense grid is rebuilt"):  # its bounds move with the particles
        dense.snapshot()


def test_nan_pose_stops_naming_the_link():
    soil = MPMSoil([small_world()], [box_body(20.0)], cpu_profile(0.08))
    links = LinkStates(pos=np.array([[[0, 0, np.nan]]]), quat=np.array([[[1.0, 0, 0, 0]]]),
                       com_vel=np.zeros((1, 1, 3)), ang_vel=np.zeros((1, 1, 3)))
    with pytest.raises(CouplingError, match="link position input for env 0, link box at tick 0"):
        soil.step(links)


def test_pit_in_the_host_lets_feet_sink(g1_model):
    from softtrack.host.mujoco_host import MujocoHost, RobotState
    from softtrack.terrain.map import build_map
    from softtrack.terrain.rigid import rigid_boxes

    tile = build_map(0).tiles_of("sand")[0]
    boxes = rigid_boxes(tile.origin, tile.strips, tile.rocks, bed_for_depth(0.14))
    host = MujocoHost(2, rigid_parts=[boxes, boxes])
    o = tile.origin
    for e, (x, y) in enumerate(((1.3, 0.5), (-1.0, 0.5))):  # over the open pit / on the apron
        host.reset([e], RobotState(root_pos=np.array([[o[0] + x, o[1] + y, 0.793]]), root_quat=np.array([[1.0, 0, 0, 0]]),
                                   root_lin_vel=np.zeros((1, 3)), root_ang_vel=np.zeros((1, 3)),
                                   joint_pos=host.robot.default_pos[None], joint_vel=np.zeros((1, 29))))
    for _ in range(50):
        host.step(np.zeros((2, 29)))
    pit_z, apron_z = host.datas[0].qpos[2], host.datas[1].qpos[2]
    assert 0.10 < apron_z - pit_z < 0.16  # the bed floor at -0.14 m holds the feet


def test_evaluate_on_mpm_short(tmp_path):
    from softtrack.cli import main

    out = tmp_path / "mpm"
    assert main(["evaluate", "--soil", "mpm", "--voxel", "0.08", "--families", "mud", "--clips", "dev:dev0_5s",
                 "--duration", "0.1", "--depth", "0.06", "--out", str(out)]) == 0
    r = json.loads((out / "evaluation.json").read_text())
    assert r["soil_backend"] == "mpm" and r["families"]["mud"]["soil_contact_s"] > 0
    assert r["soil"]["materials"]["mud"]["viscosity"]["value"] == 100.0
    assert (out / "soil_readback.json").is_file()


@pytest.mark.parametrize("depth", ["0.01", "0.2"])
def test_bad_depth_refused(tmp_path, depth, capsys):
    from softtrack.cli import main

    assert main(["evaluate", "--soil", "mpm", "--depth", depth, "--out", str(tmp_path / "x")]) == 2
    assert "outside [0.02, 0.14]" in capsys.readouterr().err
    assert not (tmp_path / "x" / "evaluation.json").exists()


@pytest.mark.long
def test_guided_foot_sand_and_mud_extraction_work_differ():
    from softtrack.probes.guided_foot import GuidedFootConfig, run_case

    cfg = GuidedFootConfig(mpm=cpu_profile(0.08), cycles=1)
    sand, mud = run_case(cfg, "sand", 0.06), run_case(cfg, "mud", 0.06)
    ws, wm = sand["cycles"][0]["positive_actuator_work_j"], mud["cycles"][0]["positive_actuator_work_j"]
    assert sand["finite"] and mud["finite"]
    assert abs(ws - wm) > 0.05 * max(ws, wm), (ws, wm)
    for c in (sand, mud):
        cy = c["cycles"][0]
        assert cy["peak_material_force_n"] > 0 and cy["floor_penetration_m"] >= 0


def test_host_contact_forces_and_undesired_signal(g1_model):
    from softtrack.host.mujoco_host import MujocoHost, RobotState
    from softtrack.soil.coupling import undesired_contacts

    host = MujocoHost(1)
    host.reset([0], RobotState(root_pos=np.array([[0, 0, 0.76]]), root_quat=np.array([[1.0, 0, 0, 0]]),
                               root_lin_vel=np.zeros((1, 3)), root_ang_vel=np.zeros((1, 3)),
                               joint_pos=host.robot.default_pos[None], joint_vel=np.zeros((1, 29))))
    for _ in range(25):
        host.step(np.zeros((1, 29)))
    f = host.contact_force_per_body(0)
    feet = [host.body_id(n) for n in ("left_ankle_roll_link", "right_ankle_roll_link")]
    assert f[feet].sum() == pytest.approx(33.34 * 9.81, rel=0.25)  # standing: the feet carry the weight
    selected = np.ones(host.model.nbody, bool)
    selected[feet] = False  # foot assemblies are exempt from the penalty
    assert undesired_contacts(f[None], np.zeros((1, host.model.nbody)), selected)[0] == 0
    selected[feet] = True
    assert undesired_contacts(f[None], np.zeros((1, host.model.nbody)), selected)[0] == 2


def test_probe_cli(tmp_path, capsys):
    out = tmp_path / "em"
    res = subprocess.run([sys.executable, "-m", "softtrack.cli", "probe", "effective-mass", "--samples-per-clip", "5",
                          "--out", str(out)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-1500:]
    r = json.loads((out / "effective_mass.json").read_text())
    for link, v in r["links"].items():
        assert v["samples"] == 15 and v["median_kg"] > r["nominal_mass_kg"][link]
    assert (out / "effective_mass.png").is_file() and (out / "receipt.json").is_file()
    code, _, err = run_main(capsys, "probe", "guided-foot", "--materials", "clay", "--out", str(tmp_path / "gf"))
    assert code == 2 and "clay" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "gf" / "guided_foot.json").exists()


def test_surface_window_reads_the_top_particles_and_bridges_squares_finer_than_their_spacing():
    """The surface a video draws (SoilBackend.surface_window) on an untouched bed: the top layer of
    particle centres in every square over the material (2 cm squares, 4 cm spacing at an 8 cm voxel:
    empty squares take their neighbours' top), NaN beyond it."""
    soil = MPMSoil([small_world(origin=(3.0, -2.0))], [box_body(5.0)], cpu_profile(0.08))
    q = soil.state.particle_q.numpy()
    top = q[:, 2].max()
    lo = np.array([3.0 - 0.4, -2.0 + soil.worlds[0].patch_y[0]])
    win = soil.surface_window(0, lo, 40, 0.02)  # 0.8 m along x: the strip (x -0.3..0.3) and 0.1 m beyond each side
    inside = win[6:34]  # squares whose centres lie over the strip (x from -0.28 to 0.27)
    assert np.isfinite(inside[:, :20]).all() and np.allclose(inside[:, :20], top)
    assert np.isnan(win[:3]).all() and np.isnan(win[-3:]).all()
