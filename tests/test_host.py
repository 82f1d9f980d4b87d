"""MuJoCo host: PD law inside the tick, effort clipping, next-tick wrenches, subset resets, noise."""

import mujoco
import numpy as np
import pytest

from softtrack.env.reference import reference_state
from softtrack.host.mujoco_host import MujocoHost, NonFiniteStateError, ResetNoise, RobotState, apply_reset_noise
from softtrack.rotations import quat_error_angle, quat_from_rpy, yaw_of


def _stand(n=1, z=0.793):
    return RobotState(root_pos=np.tile([0, 0, z], (n, 1)), root_quat=np.tile([1.0, 0, 0, 0], (n, 1)),
                      root_lin_vel=np.zeros((n, 3)), root_ang_vel=np.zeros((n, 3)),
                      joint_pos=np.zeros((n, 29)), joint_vel=np.zeros((n, 29)))


def test_model_facts():
    h = MujocoHost(1)
    assert (h.model.nq, h.model.nv, h.model.nu) == (36, 35, 29)
    # the MJCF's fourteen foot/floor contact pairs (friction 0.8, solref 0.01) are kept
    assert h.model.npair == 14 and np.allclose(h.model.pair_friction[:, 0], 0.8)
    from softtrack.host.scene import SceneConfig, build_model

    assert build_model(SceneConfig(ground=False))[0].npair == 0
    assert h.dt == 0.005 and h.control_dt == pytest.approx(0.02)


@pytest.mark.parametrize("command", [0.7, 20.0])
def test_pd_torque_recomputed_every_tick_and_clipped(command):
    h = MujocoHost(1)
    st = _stand()
    st.joint_vel[:] = np.random.default_rng(1).uniform(-2, 2, (1, 29))
    h.reset([0], st)
    h.set_command(np.full((1, 29), command))
    assert np.allclose(h.targets[0], h.robot.action_to_target(np.full(29, command)))
    d = h.datas[0]
    rob = h.robot
    for _ in range(4):
        q, qd = d.qpos[h.qpos_adr].copy(), d.qvel[h.dof_adr].copy()
        h.tick()
        want = np.clip(rob.kp * (h.targets[0] - q) - rob.kd * qd, -rob.effort_limit, rob.effort_limit)
        assert np.allclose(h.applied_torque()[0], want, atol=1e-9)
    if command == 20.0:
        assert np.any(np.isclose(np.abs(h.applied_torque()[0]), rob.effort_limit))
        # the hip roll cap is the training 139 N*m, not the MJCF's 88
        i = list(rob.joint_names).index("left_hip_roll_joint")
        assert h.model.actuator_forcerange[h.model.actuator("left_hip_roll_joint").id][1] == 139.0
        assert rob.effort_limit[i] == 139.0


def _momentum_z(h, e=0):
    d = h.datas[e]
    mujoco.mj_forward(h.model, d)  # velocities of the current state (mj_step leaves the pre-step ones)
    mujoco.mj_subtreeVel(h.model, d)
    return h.model.body_subtreemass[1] * d.subtree_linvel[1][2]


def test_external_wrench_acts_for_one_tick_only():
    a, b = MujocoHost(1), MujocoHost(1)
    for h in (a, b):
        h.reset([0], _stand(z=2.0))  # in the air: only gravity, drives and our force
        h.set_command(np.zeros((1, 29)))
    a.apply_link_wrenches(0, ["pelvis"], np.array([[0, 0, 100.0, 0, 0, 0]]))
    a.tick()
    b.tick()
    dp1 = _momentum_z(a) - _momentum_z(b)
    assert dp1 == pytest.approx(100.0 * 0.005, rel=0.02)
    assert np.all(a.datas[0].xfrc_applied == 0)
    a.tick()
    b.tick()
    assert _momentum_z(a) - _momentum_z(b) == pytest.approx(dp1, rel=0.02)
    with pytest.raises(NonFiniteStateError, match="wrench"):
        a.apply_link_wrenches(0, ["pelvis"], np.array([[0, 0, np.nan, 0, 0, 0]]))


def test_reset_subset_keeps_others(embedded_clip):
    h = MujocoHost(3)
    ref = reference_state(embedded_clip, 100)
    h.reset([0, 1, 2], RobotState(*(np.repeat(getattr(ref, f), 3, 0) for f in ref.__dataclass_fields__)))
    h.set_command(np.zeros((3, 29)))
    for _ in range(10):
        h.tick()
    before = [d.qpos.copy() for d in h.datas]
    h.reset([1], reference_state(embedded_clip, 2000))
    assert np.array_equal(h.datas[0].qpos, before[0]) and np.array_equal(h.datas[2].qpos, before[2])
    r2 = reference_state(embedded_clip, 2000)
    assert np.allclose(h.datas[1].qpos[0:3], r2.root_pos[0])
    assert np.allclose(h.state().joint_pos[1], r2.joint_pos[0])
    assert np.allclose(h.state().root_ang_vel[1], r2.root_ang_vel[0])


def test_reset_noise_bounds():
    noise = ResetNoise()
    base = _stand(2000)
    base.root_quat[:] = quat_from_rpy(0, 0, 0.5)
    out = apply_reset_noise(base, noise, np.random.default_rng(0))
    d = out.root_pos - base.root_pos
    assert np.abs(d[:, :2]).max() <= 0.02 and np.abs(d[:, :2]).max() > 0.018 and np.all(d[:, 2] == 0)
    yaw_only = apply_reset_noise(base, ResetNoise(root_roll_pitch=0.0), np.random.default_rng(1))
    dyaw = np.angle(np.exp(1j * (yaw_of(yaw_only.root_quat) - 0.5)))
    assert np.abs(dyaw).max() <= 0.10 + 1e-9 and np.abs(dyaw).max() > 0.09
    tilt = quat_error_angle(out.root_quat, base.root_quat)
    assert tilt.max() <= np.sqrt(0.03 ** 2 * 2 + 0.1 ** 2) + 1e-6
    assert np.abs(out.joint_pos).max() <= 0.03 and np.abs(out.joint_pos).max() > 0.029
    dv = out.root_lin_vel - base.root_lin_vel
    assert np.abs(dv[:, :2]).max() <= 0.05 and np.all(dv[:, 2] == 0)
    assert np.all(out.root_ang_vel == 0) and np.all(out.joint_vel == 0)


def test_non_finite_command_stops():
    h = MujocoHost(2)
    cmd = np.zeros((2, 29))
    cmd[1, 3] = np.inf
    with pytest.raises(NonFiniteStateError, match="env 1, joint left_knee_joint"):
        h.step(cmd)


def test_an_environment_mujoco_found_unstable_stops_the_run_or_marks_a_trial():
    # a force no robot survives: MuJoCo finds the acceleration huge, resets that environment to its
    # default state and counts a warning; the state stays finite, so only the warning tells
    h = MujocoHost(2)
    h.apply_link_wrenches(1, ["pelvis"], np.array([[0, 0, 1e14, 0, 0, 0]]))
    with pytest.raises(NonFiniteStateError, match="qacc became NaN or huge in env 1"):
        h.step(np.zeros((2, 29)))
    trials = h.replica([0, 1])
    assert trials.on_divergence == "mark"
    trials.apply_link_wrenches(0, ["pelvis"], np.array([[0, 0, 1e14, 0, 0, 0]]))
    trials.step(np.zeros((2, 29)))
    assert trials.diverged.tolist() == [True, False]
    trials.diverged[:] = False
    trials.step(np.zeros((2, 29)))  # the counter was consumed: a later step is not marked again
    assert not trials.diverged.any()


def test_threaded_stepping_matches_serial(embedded_clip):
    states = [reference_state(embedded_clip, f) for f in (100, 900, 2500, 4000)]
    out = []
    for threads in (1, 2):
        h = MujocoHost(4, threads=threads)
        for e, st in enumerate(states):
            h.reset([e], st)
        rng = np.random.default_rng(0)
        for _ in range(10):
            h.step(rng.uniform(-1, 1, (4, 29)))
        out.append(np.stack([d.qpos.copy() for d in h.datas]))
    assert np.array_equal(out[0], out[1])


def test_visual_meshes_dropped_without_changing_the_physics():
    """The physics model leaves out the MJCF's visual meshes (71 MB, 0.8 s per compile); a G1
    falling and kicking onto a tile's boxes moves bit for bit as with the meshes kept."""
    from dataclasses import replace

    from softtrack.host.scene import SceneConfig, build_model
    from softtrack.terrain.geometry import bed_for_depth
    from softtrack.terrain.rigid import rigid_boxes

    boxes = rigid_boxes((-1.0, -0.5), (), (), bed_for_depth(0.06))
    cfg = SceneConfig(terrain_slots=len(boxes))
    lean = build_model(cfg, boxes=boxes)[0]
    full = build_model(replace(cfg, visual_meshes=True), boxes=boxes)[0]
    mesh = mujoco.mjtGeom.mjGEOM_MESH
    assert int((lean.geom_type == mesh).sum()) == 0 and int((full.geom_type == mesh).sum()) > 30
    assert lean.nbuffer < full.nbuffer / 100
    assert np.array_equal(lean.body_mass, full.body_mass) and np.array_equal(lean.body_inertia, full.body_inertia)
    states = []
    for m in (lean, full):
        d = mujoco.MjData(m)
        d.qpos[:3] = [0.0, 0.0, 0.9]
        d.ctrl[:] = 0.3 * np.sin(np.arange(m.nu))
        for _ in range(300):
            mujoco.mj_step(m, d)
        assert d.ncon > 0
        states.append(np.concatenate([d.qpos, d.qvel]))
    assert np.array_equal(states[0], states[1])
