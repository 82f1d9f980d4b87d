"""The MPC (planner/mpc.py, model.py, estimate.py): a model built from its own options, trials started from the
estimate, identification that finds a scaled soil, and, with everything made equal, the oracle planner again.

Real cases, small: one or two environments on the surrogate, a few candidates, under 2 s of robot time each.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from softtrack.eval.evaluate import EvaluateConfig, run_evaluation
from softtrack.planner.config import MPCConfig, PlannerConfig, PlannerInputError
from softtrack.planner.mpc import MPCPolicy
from softtrack.policy.teachers import load_teacher
from softtrack.soil.config import SoilConfig
from softtrack.soil.surrogate import (
    HANDSET_MATERIALS,
    SurrogateConfig,
    SurrogateSoil,
    load_materials,
    scale_material,
)

SMALL = PlannerConfig(samples=3, horizon=4, interval=2)


@pytest.fixture(scope="module")
def teacher():
    return load_teacher(None)


def mpc_runner(teacher, preset: str, family: str = "mud", mpc: MPCConfig = MPCConfig(), obs_noise: bool = True,
               planner: PlannerConfig = SMALL, seed: int = 23):
    """A real evaluation loop (one environment, the first dev clip) driven by an MPC, on a surrogate world."""
    from softtrack.env.observations import ObservationNoise
    from softtrack.env.reference import EnvTask
    from softtrack.eval.rollout import TrackingRunner
    from softtrack.motion.library import window_set
    from softtrack.soil.setup import build_world
    from softtrack.terrain.map import build_map
    from softtrack.terrain.placement import PlacementConfig, Placer

    tasks = [EnvTask(family, window_set("dev")[0])]
    placer = Placer(build_map(0), PlacementConfig(), seed=seed)
    soil = SoilConfig(backend="surrogate", surrogate=SurrogateConfig(preset=preset))
    host, coupling = build_world(soil, [family], placer, drive=teacher.drive)
    policy = MPCPolicy(teacher, planner, mpc, seed=seed)
    return TrackingRunner(tasks, policy, seed=seed, host=host, placer=placer, coupling=coupling,
                          obs_noise=ObservationNoise() if obs_noise else None), policy


def test_the_model_is_built_from_the_mpc_options_alone(teacher):
    """Changing the world's preset leaves the model's parameters and hash at t = 0 unchanged; changing the MPC's
    prior changes them (so the check can fail)."""
    models = {}
    for world, prior in (("mpm_voxel0.01_v2", "mpm_voxel0.01_v2"), ("handset", "mpm_voxel0.01_v2"),
                         ("mpm_voxel0.01_v2_x2", "mpm_voxel0.01_v2"), ("mpm_voxel0.01_v2", "handset")):
        r, p = mpc_runner(teacher, world, mpc=MPCConfig(prior=prior))
        sm = p.soil_model
        models[(world, prior)] = (sm.hash, sm.soil._param_rows.copy(), r.coupling.soil._param_rows.copy())
    base = models[("mpm_voxel0.01_v2", "mpm_voxel0.01_v2")]
    for key in (("handset", "mpm_voxel0.01_v2"), ("mpm_voxel0.01_v2_x2", "mpm_voxel0.01_v2")):
        h, rows, world_rows = models[key]
        assert h == base[0] and np.array_equal(rows, base[1]), key
        assert not np.array_equal(world_rows, base[2])  # the worlds did differ
    assert models[("mpm_voxel0.01_v2", "handset")][0] != base[0]
    assert not np.array_equal(models[("mpm_voxel0.01_v2", "handset")][1], base[1])


def test_the_trials_start_from_the_estimate_with_the_observation_draws(teacher):
    """After a few steps with observation noise on, the trials' joint angles and velocities differ from the
    world's by exactly the corruption the real observation got (float32), the base velocity by the MPC's own
    noise and the position by its integral; nothing of the world's solver warm start is in the trials."""
    r, p = mpc_runner(teacher, "mpm_voxel0.01_v2")
    for _ in range(3):
        r.step()
    inp = r.policy_input()
    p.estimate.update(inp, inp.ref_anchor_pos, r.core.ep_steps * r.host.control_dt)
    p._load_trials()
    h, w = r.host, p.world.host
    qa, da = np.arange(h.model.nq)[h.qpos_adr], np.arange(h.model.nv)[h.dof_adr]
    from softtrack.teacher import OBS_SLICES as S

    true_q, true_v = inp.qpos[0], inp.qvel[0]
    obs = inp.teacher[0].astype(np.float64)
    drawn_q = obs[S["dof_pos"]] - (true_q[qa] - h.robot.default_pos)
    drawn_v = obs[S["dof_vel"]] - true_v[da]
    assert np.abs(drawn_q).max() > 1e-3 and np.abs(drawn_v).max() > 0.05  # the corruption is there
    for k in range(SMALL.samples):
        d = w.datas[k]
        np.testing.assert_allclose(d.qpos[qa] - true_q[qa], drawn_q, atol=1e-12)
        np.testing.assert_allclose(d.qvel[da] - true_v[da], drawn_v, atol=1e-12)
        np.testing.assert_allclose(d.qvel[3:6], obs[S["base_ang_vel"]], atol=1e-12)
        dv = d.qvel[0:3] - true_v[0:3]
        assert 0 < np.linalg.norm(dv) < 1.0  # the MPC's velocity noise (0.1 m/s per axis)
        np.testing.assert_allclose(d.qpos[0:3] - true_q[0:3], p.estimate.drift[0], atol=1e-12)
        assert np.all(d.qacc_warmstart == 0)
    assert np.linalg.norm(p.estimate.drift[0]) > 0
    # the tilt matches the corrupted gravity: the trial's gravity in the body frame is the observation's
    from softtrack.env.observations import gravity_in_body

    g = gravity_in_body(inp.qpos[:, 3:7]) + inp.gravity_noise
    g /= np.linalg.norm(g, axis=-1, keepdims=True)
    np.testing.assert_allclose(gravity_in_body(w.datas[0].qpos[3:7][None]), g, atol=1e-9)


@pytest.mark.parametrize("part", ["joint_vel", "tilt"])
def test_an_exact_part_of_the_estimate_is_the_worlds_and_the_rest_stays_noisy(teacher, part):
    """--mpc.exact-parts (the estimate's price, part by part): the named part is the world's, every other part keeps
    the very draws it has without the option (the noise streams do not move)."""
    from softtrack.env.observations import gravity_in_body

    est = {}
    for parts in ((), (part,)):
        r, p = mpc_runner(teacher, "mpm_voxel0.01_v2", mpc=MPCConfig(exact_parts=parts))
        for _ in range(3):
            r.step()
        inp = r.policy_input()
        q, v = p.estimate.update(inp, inp.ref_anchor_pos, r.core.ep_steps * r.host.control_dt)
        est[parts] = (q[0].copy(), v[0].copy(), inp.qpos[0].copy(), inp.qvel[0].copy())
    h = r.host
    qa, da = np.arange(h.model.nq)[h.qpos_adr], np.arange(h.model.nv)[h.dof_adr]
    (q0, v0, tq, tv), (q1, v1, tq1, _) = est[()], est[(part,)]
    np.testing.assert_array_equal(tq, tq1)  # the same world (the estimate changes nothing the world does)
    if part == "joint_vel":
        assert np.abs(v0[da] - tv[da]).max() > 0.05 and np.array_equal(v1[da], tv[da])
        np.testing.assert_array_equal(q1, q0)
        np.testing.assert_array_equal(v1[:6], v0[:6])
    else:
        tilt = lambda qq: gravity_in_body(qq[None, 3:7])[0]  # noqa: E731
        assert np.linalg.norm(tilt(q0) - tilt(tq)) > 1e-3 and np.linalg.norm(tilt(q1) - tilt(tq)) < 1e-9
        np.testing.assert_array_equal(q1[qa], q0[qa])
        np.testing.assert_array_equal(v1, v0)
    with pytest.raises(PlannerInputError, match="exact-parts"):
        MPCConfig(exact_parts=("elbows",)).check()
    with pytest.raises(PlannerInputError, match="estimate noisy"):
        MPCConfig(estimate="exact", exact_parts=("tilt",)).check()


def test_the_attitude_filter_tilts_less_wrong_than_one_gravity_reading(teacher):
    """--mpc.estimate filtered: from the same corrupted gyro and gravity readings (the same draws), the filter's mean
    tilt error is well under the raw reading's, and its resume state comes back; with a gain of 1 it is the raw
    reading's tilt again (the mutation: no gyro, no averaging)."""
    mean = {}
    for mode, gain in (("noisy", 0.1), ("filtered", 0.1), ("filtered", 1.0)):
        r, p = mpc_runner(teacher, "mpm_voxel0.01_v2", family="ground",
                          mpc=MPCConfig(estimate=mode, tilt_gain=gain, identify="off"),
                          planner=PlannerConfig(samples=1, horizon=2, interval=2))
        for _ in range(60):
            r.step()
        mean[(mode, gain)] = p.summary()["estimate"]["mean_tilt_error_rad"][0]
        if mode == "filtered" and gain == 0.1:
            snap = p.estimate.snapshot()
            q = p.estimate.q_hat.copy()
            p.estimate.q_hat[:] = [1.0, 0.0, 0.0, 0.0]
            p.estimate.restore(snap)
            np.testing.assert_array_equal(p.estimate.q_hat, q)
    assert mean[("filtered", 0.1)] < 0.5 * mean[("noisy", 0.1)], mean
    # a resume point of before the tilt error was logged (two error columns) still resumes
    snap = p.snapshot()
    s_, m_, k_ = snap["estimate_errors"]
    snap["estimate_errors"] = (s_[:, :2], m_[:, :2], k_)
    p.restore(snap)
    r.step()
    assert p.estimate_error_sum.shape == (1, 3)
    assert mean[("filtered", 1.0)] == pytest.approx(mean[("noisy", 0.1)], rel=0.1), mean
    with pytest.raises(PlannerInputError, match="tilt-gain"):
        MPCConfig(estimate="filtered", tilt_gain=0.0).check()


def test_with_everything_equal_the_mpc_is_the_oracle_planner(tmp_path):
    """Estimate exact, identification off, the model's prior equal to the world: the MPC's evaluation equals the
    oracle planner's bit for bit (measured: the fresh solver state changes nothing here), observation noise on."""
    pl = PlannerConfig(samples=3, horizon=6, interval=2)
    common = dict(families=("mud",), clips=("dev:dev0_5s",), duration=0.6, seed=23, planner=pl)
    exact = MPCConfig(estimate="exact", identify="off")
    ev = {}
    for name, policy, preset in (("oracle", "planner", "mpm_voxel0.01_v2"), ("mpc", "mpc", "mpm_voxel0.01_v2")):
        soil = SoilConfig(backend="surrogate", surrogate=SurrogateConfig(preset=preset))
        ev[name] = run_evaluation(EvaluateConfig(policy=policy, mpc=exact, soil=soil, out=tmp_path / name, **common),
                                  progress=False)
    q = {k: v["_runner"].log.view()["qstate"] for k, v in ev.items()}
    assert np.array_equal(q["oracle"], q["mpc"])
    assert ev["oracle"]["families"] == ev["mpc"]["families"]
    assert ev["mpc"]["privileged"] is False and ev["mpc"]["mpc"]["estimate"]["mode"] == "exact"


@pytest.mark.parametrize("world,same", [("mpm_voxel0.01_v2", True), ("mpm_voxel0.01_v2_x2", False)])
def test_a_trial_replays_the_world_only_when_the_model_is_the_world(teacher, world, same):
    """Estimate exact, identification off: a trial started from the MPC's estimate and model and stepped with the
    real action reaches the real next state bit for bit when the world is the prior, and not when the world's
    soil is twice as stiff (the trials do not step the world's soil)."""
    r, p = mpc_runner(teacher, world, mpc=MPCConfig(estimate="exact", identify="off"), obs_noise=False)
    for _ in range(8):
        r.step()
    inp = r.policy_input()
    p.estimate.update(inp, inp.ref_anchor_pos, r.core.ep_steps * r.host.control_dt)
    p._load_trials()
    a = teacher.act(inp.teacher)
    p.world.step(np.repeat(a, p.world.k, axis=0))
    r.policy = lambda _inp: a
    r.step()
    assert np.array_equal(p.world.host.buffers["qstate"][0], r.host.buffers["qstate"][0]) is same


def test_rls_finds_a_scaled_soil_within_a_second_of_contact(teacher):
    """In the x2 world the mud stiffness and damping scales come within 25 % of 2 after a second of mud contact
    (load noise and gain error on), its friction (none in the prior's mud) stays at 1 and its lateral scale near
    the truth, 1; the sand scales, untouched, stay at the prior."""
    r, p = mpc_runner(teacher, "mpm_voxel0.01_v2_x2", planner=PlannerConfig(samples=1, horizon=2, interval=2))
    for _ in range(60):
        r.step()
    sm = p.soil_model
    assert sm.contact_ticks[0, 1] * sm.dt >= 1.0
    sc = sm.scales()[0]
    assert abs(sc[4] / 2 - 1) < 0.25 and abs(sc[5] / 2 - 1) < 0.25, sc
    assert sc[6] == 1.0 and np.all(sc[:4] == 1.0), sc
    assert len(sm.log) == 1 and sm.log[0]["t_s"] == 1.0


def test_the_bank_holds_every_form_the_priors_terms_make():
    from softtrack.planner.model import bank_forms

    prior, _ = load_materials("mpm_voxel0.01_v2")  # both materials have relax_K and floor_length
    forms = bank_forms(prior, ("relax", "floor"))
    assert len(forms) == 16 and forms[0][0] == "the prior" and forms[0][1] == prior
    assert len({tuple(sorted((k, v) for k, v in m.items())) for _, m in forms}) == 16  # all different
    assert len(bank_forms(prior, ("relax",))) == 4
    hand, _ = load_materials("handset")  # neither term: the bank is the prior alone
    assert len(bank_forms(hand, ("relax", "floor"))) == 1
    with pytest.raises(PlannerInputError, match="bank-terms"):
        MPCConfig(bank_terms=("cohesion",)).check()
    with pytest.raises(PlannerInputError, match="twice"):
        MPCConfig(bank_terms=("relax", "relax")).check()


@pytest.mark.parametrize("world, sand_form", [("cpu_voxel0.04", "sand without relax and floor"),
                                              ("mpm_voxel0.01_v2", "the prior")])
def test_the_bank_finds_the_form_of_the_sand_and_the_trials_use_it(teacher, world, sand_form):
    """cpu_voxel0.04's sand has neither the shear relaxation nor the floor term the prior's has: within a second of
    sand contact the bank's posterior is on the forms without them (whatever their mud: a sand tile says nothing of
    it), and the trials' sand is that form; in the prior's own world it stays on the prior."""
    r, p = mpc_runner(teacher, world, family="sand", mpc=MPCConfig(identify="bank"),
                      planner=PlannerConfig(samples=1, horizon=2, interval=2))
    for _ in range(50):
        r.step()
    sm = p.soil_model
    assert sm.contact_ticks[0, 0] * sm.dt >= 0.8 and sm.contact_ticks[0, 1] == 0
    post = sm.posterior()[:, 0]
    on = [j for j, (name, _) in enumerate(sm.forms) if name.split(", mud")[0] == sand_form
          or (sand_form == "the prior" and name.startswith("mud"))]
    assert post[on].sum() > 0.95, [(sm.forms[j][0], round(post[j], 3)) for j in np.argsort(-post)[:4]]
    chosen = sm.forms[int(sm.chosen[0])][1]["sand"]
    chosen_relax = chosen.relax_K
    assert (chosen.relax_K == 0) == (sand_form != "the prior")
    trial = p.world.coupling.soil
    col = trial._param_names.index("relax_K")
    sand_row = trial.mat[0][sm.view._base_materials()[0] == 1][0]  # the trial world's sand row
    assert trial._param_rows[sand_row, col] == chosen.relax_K
    assert len(sm.log) == 1 and sm.log[0]["form"] == [int(sm.chosen[0])]
    # the resume point holds the posterior and the choice: restored over a model forced back to the prior
    snap, logw, chosen, height = sm.snapshot(), sm.logw.copy(), sm.chosen.copy(), sm.view.height.copy()
    sm.logw[:] = 0.0
    sm.theta[:] = 1.0
    sm._select()
    sm.restore(snap)
    np.testing.assert_array_equal(sm.logw, logw)
    np.testing.assert_array_equal(sm.chosen, chosen)
    np.testing.assert_array_equal(sm.view.height, height)
    assert sm.materials(np.ones(1))[0]["sand"].relax_K == chosen_relax


def test_the_follower_force_is_linear_in_the_scales(teacher):
    """The identification's model: a world of the prior x s (all eight scales) stepped along the same link poses as
    the model gives each foot the force phi . s + rest, phi and rest read off the model at scale 1 (the property
    that lets one follower serve any estimate); a wrong regressor (rest dropped) misses."""
    r, p = mpc_runner(teacher, "mpm_voxel0.01_v2", mpc=MPCConfig(identify="rls", load_noise=0.0, load_gain_error=0.0),
                      planner=PlannerConfig(samples=1, horizon=2, interval=2))
    sm = p.soil_model
    sm.identify = False  # keep the model at scale 1 while the test reads it
    prior, _ = load_materials("mpm_voxel0.01_v2")
    s = np.array([1.7, 0.6, 0.3, 2.2, 2.5, 0.4, 1.5, 0.7])
    scaled = {"sand": scale_material(prior["sand"], *s[:4]), "mud": scale_material(prior["mud"], *s[4:])}
    other = SurrogateSoil(list(sm.soil.worlds), sm.soil.bodies, replace(sm.scfg, kernel="numpy"), dt=sm.dt)
    other.set_materials(scaled)

    class Follower:  # the scaled world, stepped at every tick beside the model with the same link poses
        def step(self, links, collider_mass=None):
            other.step(links)

        def retile(self, i, spec):
            other.retile(i, spec)

        def reset(self, ids):
            other.reset(ids)

    r.coupling.followers.append(Follower())
    checked = horizontal = 0
    for _ in range(30):
        r.step()
        phi, rest = sm.regressors()
        fz = other.wrench[0, sm.feet, 0:3]
        pred = np.einsum("fai,i->fa", phi[0], s) + rest[0]
        np.testing.assert_allclose(pred, fz, rtol=1e-9, atol=1e-6)
        if np.any(rest[0] != 0):
            assert not np.allclose(np.einsum("fai,i->fa", phi[0], s), fz, rtol=1e-9, atol=1e-6)
        checked += int(np.any(np.abs(fz[:, 2]) > 50))
        horizontal += int(np.any(np.abs(fz[:, :2]) > 5))
    assert checked > 5 and horizontal > 5  # the feet were loaded, and sheared
    np.testing.assert_allclose(sm.soil.height[0], other.height[0], atol=1e-12)  # the heightfield ignores the scales


def test_grouped_worlds_step_like_separate_soils(teacher):
    """set_world_materials: two worlds of one soil with different materials step exactly like two soils with
    those materials (Warp kernel), so the trials' per-robot models are the models they claim."""
    from softtrack.host.mujoco_host import MujocoHost
    from softtrack.soil.coupling import collider_bodies_from_mujoco

    r, _ = mpc_runner(teacher, "mpm_voxel0.01_v2", planner=PlannerConfig(samples=1, horizon=2, interval=2))
    bodies = collider_bodies_from_mujoco(MujocoHost(1).model)
    world = r.coupling.soil.worlds[0]
    a = {k: scale_material(v, 2.0, 0.5) for k, v in HANDSET_MATERIALS.items()}
    b = dict(HANDSET_MATERIALS)
    grouped = SurrogateSoil([world, world], bodies, SurrogateConfig(preset="handset"))
    grouped.set_world_materials([1, 0], [a, b])
    sep = [SurrogateSoil([world], bodies, SurrogateConfig(preset="handset")) for _ in range(2)]
    sep[0].set_materials(b)  # world 0 is in group 1 (b), world 1 in group 0 (a)
    sep[1].set_materials(a)
    apart = 0.0
    for _ in range(12):
        r.step()
        links = r.coupling.link_states()
        two = type(links)(**{k: np.concatenate([getattr(links, k)] * 2) for k in ("pos", "quat", "com_vel", "ang_vel")})
        W = grouped.step(two)
        for i in range(2):
            assert np.array_equal(W[i], sep[i].step(links)[0]), i
        apart = max(apart, float(np.abs(W[0] - W[1]).max()))
    assert apart > 1.0  # the two materials did push differently


def test_robust_scoring_runs_k_times_m_trials_and_pools_them(teacher):
    """--mpc.robust-models 3: three model soils per candidate (the estimate x exp(-0.4), 1, exp(0.4)), the
    worst of them kept as the candidate's score."""
    mpc = MPCConfig(robust_models=3, robust_score="worst", identify="off")
    r, p = mpc_runner(teacher, "mpm_voxel0.01_v2", mpc=mpc, planner=PlannerConfig(samples=2, horizon=3, interval=1))
    p.trials = []
    for _ in range(3):
        r.step()
    assert p.world.k == 6 and p.trial_env_steps == 3 * 2 * 3 * 3
    soil = p.world.coupling.soil
    rows = soil._param_rows
    mud_kphi = [rows[soil.mat[c][soil.mat[c] > 0].max(), 2] for c in range(6)]  # each copy's mud row
    prior_kphi = load_materials("mpm_voxel0.01_v2")[0]["mud"].k_phi * p.soil_model.scales()[0, 4]
    np.testing.assert_allclose(sorted(set(np.round(mud_kphi, 6))), np.round(prior_kphi * np.exp([-0.4, 0, 0.4]), 6))


def test_cli_mpc_records_its_options(tmp_path, capsys):
    from softtrack.cli import main

    out = tmp_path / "m"
    assert main(["evaluate", "--policy", "mpc", "--soil", "surrogate", "--families", "mud", "--clips", "dev:dev0_5s",
                 "--duration", "0.2", "--planner.samples", "2", "--planner.horizon", "2", "--mpc.robust-models", "2",
                 "--out", str(out)]) == 0
    ev = json.loads((out / "evaluation.json").read_text())
    assert ev["privileged"] is False and ev["policy"]["policy"] == "mpc"
    assert ev["policy"]["mpc"]["robust_models"] == 2 and ev["mpc"]["model_soil_ticks"] == 40
    assert ev["mpc"]["identification_truth"]["truth"] == {"stiffness": 1.0, "damping": 1.0}
    cfg = json.loads((out / "config.json").read_text())
    assert "mpc" in json.dumps(cfg)
    assert "mpc (not privileged)" in capsys.readouterr().out
    rigid = tmp_path / "r"  # flat rigid ground: no soil, so no model soil; the estimate still starts the trials
    assert main(["evaluate", "--policy", "mpc", "--families", "ground", "--clips", "dev:dev0_5s", "--duration", "0.1",
                 "--planner.samples", "2", "--planner.horizon", "2", "--out", str(rigid)]) == 0
    ev = json.loads((rigid / "evaluation.json").read_text())
    assert ev["soil_backend"] == "rigid" and ev["mpc"]["model_soil"].startswith("none")
    assert ev["mpc"]["estimate"]["mode"] == "noisy" and max(ev["mpc"]["estimate"]["max_position_error_m"]) > 0
    with pytest.raises(PlannerInputError):
        MPCConfig(scale_min=2.0).check()


def test_the_mpc_acts_in_mpm_on_its_own_model(tmp_path):
    """On Newton MPM (8 cm voxel, a shallow bed) the MPC's model follows the real feet, is identified from the MPM
    wrenches, and the evaluation names it; no world truth exists there (the world is not a scaling of the prior)."""
    from softtrack.cli import main

    out = tmp_path / "mpm"
    assert main(["evaluate", "--policy", "mpc", "--planner.samples", "2", "--planner.horizon", "2",
                 "--soil", "mpm", "--voxel", "0.08", "--depth", "0.06", "--families", "sand", "--clips", "dev:dev0_5s",
                 "--duration", "0.1", "--out", str(out)]) == 0
    ev = json.loads((out / "evaluation.json").read_text())
    m = ev["mpc"]
    assert ev["soil_backend"] == "mpm" and ev["privileged"] is False and m["planning_steps"] == 3
    assert m["model_soil_ticks"] == 20 and m["model_soil"].startswith("surrogate, prior mpm_voxel0.01_v2")
    assert m["identification_truth"]["truth"] is None
    assert len(m["scales_end"]) == 1 and len(m["scales_end"][0]) == 8
