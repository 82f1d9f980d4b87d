"""Robot spec against the report's section 5.1 numbers, the MJCF and the teacher's metadata."""

import math

import mujoco
import numpy as np
import pytest

from softtrack import robot as R

REPORT_KP = {"hip_roll_knee": 99.0984, "hip_pitch_yaw_waist_yaw": 40.1792, "ankle_waist_roll_pitch": 28.5012,
             "shoulder_elbow_wrist_roll": 14.2506, "wrist_pitch_yaw": 16.7783}
REPORT_KD = {"hip_roll_knee": 6.3088, "hip_pitch_yaw_waist_yaw": 2.5579, "ankle_waist_roll_pitch": 1.8144,
             "shoulder_elbow_wrist_roll": 0.9072, "wrist_pitch_yaw": 1.0681}
REPORT_SCALE = {"hip_roll_knee": 0.350661, "hip_pitch_yaw_waist_yaw": 0.547546, "ankle_waist_roll_pitch": 0.438577,
                "shoulder_elbow_wrist_roll": 0.438577, "wrist_pitch_yaw": 0.074501}


@pytest.mark.parametrize("group", R.DRIVE_GROUPS, ids=lambda g: g.name)
def test_gain_groups_from_armature(group):
    # Kp, Kd and action scale are computed from armature by the code; compare with the report's rounded table
    assert round(group.kp, 4) == pytest.approx(REPORT_KP[group.name], abs=1e-4)
    assert round(group.kd, 4) == pytest.approx(REPORT_KD[group.name], abs=1e-4)
    assert round(group.action_scale, 6) == pytest.approx(REPORT_SCALE[group.name], abs=1e-6)
    assert group.kp == pytest.approx(group.armature * (20 * math.pi) ** 2, rel=1e-12)
    assert group.kd == pytest.approx(4 * group.armature * 20 * math.pi, rel=1e-12)


def test_every_joint_matches_teacher_metadata(teacher, g1_model):
    meta = teacher.metadata
    names = meta["dof_names"]
    assert tuple(names) == R.JOINT_NAMES
    spec = g1_model[1]
    kp = dict(zip(names, meta["kp"]))
    kd = dict(zip(names, meta["kd"]))
    cfg = meta["experiment_config"]["robot"]
    effort = dict(zip(cfg["dof_names"], cfg["dof_effort_limit_list"]))
    vel = dict(zip(cfg["dof_names"], cfg["dof_vel_limit_list"]))
    default = cfg["init_state"]["default_joint_angles"]
    for i, j in enumerate(R.JOINT_NAMES):
        assert spec.kp[i] == pytest.approx(kp[j], rel=1e-8), j
        assert spec.kd[i] == pytest.approx(kd[j], rel=1e-8), j
        assert spec.effort_limit[i] == effort[j], j
        assert spec.velocity_limit[i] == vel[j], j
        assert spec.default_pos[i] == pytest.approx(default[j]), j


def test_hip_pitch_follows_teacher_not_report_table():
    # the report lists hip pitch with the knee (139 N*m); the teacher trained it in the 88 N*m group
    assert R.drive_group("left_hip_pitch_joint").effort_limit == 88.0
    assert R.drive_group("left_hip_roll_joint").effort_limit == 139.0
    assert R.drive_group("right_knee_joint").effort_limit == 139.0


def test_armature_matches_mjcf(g1_model):
    model, spec = g1_model
    for i, j in enumerate(R.JOINT_NAMES):
        assert model.dof_armature[model.jnt_dofadr[model.joint(j).id]] == pytest.approx(spec.armature[i], rel=1e-6), j


def test_groups_by_name(g1_model):
    spec = g1_model[1]
    legs = [j for j, m in zip(R.JOINT_NAMES, spec.leg_mask) if m]
    assert len(legs) == 12 and all(("hip" in j or "knee" in j or "ankle" in j) for j in legs)
    assert sum(spec.ankle_mask) == 4 and sum(spec.wrist_mask) == 6 and sum(spec.waist_mask) == 3
    assert sum(spec.arm_mask) == 14
    assert not np.any(spec.leg_mask & spec.arm_mask)


def test_soft_limits_are_90_percent_of_range(g1_model):
    model, spec = g1_model
    for i, j in enumerate(R.JOINT_NAMES):
        lo, hi = model.jnt_range[model.joint(j).id]
        assert spec.hard_lower[i] == lo and spec.hard_upper[i] == hi
        assert spec.soft_upper[i] - spec.soft_lower[i] == pytest.approx(0.9 * (hi - lo))
        assert (spec.soft_upper[i] + spec.soft_lower[i]) / 2 == pytest.approx((hi + lo) / 2)


def test_command_clip_and_scale(g1_model):
    spec = g1_model[1]
    big = np.full(29, 50.0)
    assert np.allclose(spec.action_to_target(big), spec.action_to_target(np.full(29, 20.0)))
    assert np.allclose(spec.action_to_target(np.ones(29)) - spec.default_pos, spec.action_scale)


def test_tracked_bodies_and_foot_capsules(g1_model):
    model, spec = g1_model
    assert len(R.TRACKED_BODIES) == 14
    for b in R.TRACKED_BODIES:
        assert model.body(b).id >= 0
    caps = spec.foot_capsules
    for link in R.FOOT_LINKS:
        mine = [c for c in caps if c.link == link]
        assert len(mine) == 7
        for c in mine:
            assert 0.008 <= c.radius <= 0.010
            assert c.p0[2] == pytest.approx(-0.025) and c.p1[2] == pytest.approx(-0.025)
            xs = (c.p0[0], c.p1[0])
            assert -0.054 - 1e-9 <= min(xs) and max(xs) <= 0.132 + 1e-9
            assert abs(c.p0[1]) <= 0.027 + 1e-9
    assert model.body_mass[model.body("left_ankle_roll_link").id] == pytest.approx(0.608, abs=1e-3)
    assert model.body_subtreemass[model.body("pelvis").id] == pytest.approx(33.34, abs=0.01)
    # the capsule endpoints reproduce the MJCF geom's centre
    g = model.geom("left_foot4_collision")
    c4 = next(c for c in caps if c.name == "left_foot4_collision")
    assert np.allclose((c4.p0 + c4.p1) / 2, model.geom_pos[g.id])
    assert model.geom_type[g.id] == mujoco.mjtGeom.mjGEOM_CAPSULE
