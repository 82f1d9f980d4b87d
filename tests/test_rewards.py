"""Section 7 reward terms, each built from constructed states and compared with its formula."""

import dataclasses
import math
from dataclasses import replace

import numpy as np
import pytest

from softtrack.env import rewards as R
from softtrack.rotations import quat_from_rpy, quat_mul


def test_anchor_pos_kernel_has_wider_vertical_tolerance():
    robot = np.array([[0.1, -0.2, 0.9]])
    ref = np.array([[0.0, 0.0, 0.6]])
    got = R.tracking_anchor_pos(robot, ref)[0]
    want = math.exp(-(0.1 ** 2) / 0.30 ** 2 - (0.2 ** 2) / 0.30 ** 2 - (0.3 ** 2) / 0.45 ** 2)
    assert got == pytest.approx(want, rel=1e-12)


def test_anchor_ori_kernel_on_a_known_angle():
    q_ref = quat_from_rpy(np.array([0.0]), np.array([0.0]), np.array([0.3]))
    q = quat_from_rpy(np.array([0.0]), np.array([0.25]), np.array([0.3]))
    # a pure pitch of 0.25 rad on top of the same yaw: error angle 0.25 rad
    assert R.tracking_anchor_ori(q, q_ref)[0] == pytest.approx(math.exp(-(0.25 ** 2) / 0.40 ** 2), rel=1e-9)
    # sign invariance of the quaternion error
    assert R.tracking_anchor_ori(-q, q_ref)[0] == pytest.approx(R.tracking_anchor_ori(q, q_ref)[0], rel=1e-12)


def test_relative_reference_translates_to_robot_xy_keeps_ref_height_and_rotates_by_heading():
    yaw_robot, yaw_ref = 0.7, -0.2
    robot_anchor = np.array([[5.0, 3.0, 0.5]])
    robot_q = quat_from_rpy(np.array([0.05]), np.array([0.0]), np.array([yaw_robot]))
    ref_anchor = np.array([[1.0, 1.0, 0.8]])
    ref_q = quat_from_rpy(np.array([0.0]), np.array([0.0]), np.array([yaw_ref]))
    ref_body = ref_anchor[:, None] + np.array([[[1.0, 0.0, 0.2]]])
    ref_body_q = ref_q[:, None]
    pos, quat = R.relative_reference(robot_anchor, robot_q, ref_anchor, ref_q, ref_body, ref_body_q)
    d = yaw_robot - yaw_ref
    want = np.array([5.0 + math.cos(d), 3.0 + math.sin(d), 0.8 + 0.2])
    np.testing.assert_allclose(pos[0, 0], want, atol=1e-9)
    # orientation: the reference body rotated by the heading difference = yaw_robot, no roll
    np.testing.assert_allclose(np.abs((quat[0, 0] * quat_from_rpy(0.0, 0.0, yaw_robot)).sum()), 1.0, atol=1e-9)


def test_body_terms_are_means_over_bodies_of_squared_3d_errors():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 14, 3)), rng.normal(size=(2, 14, 3))
    sq = ((a - b) ** 2).sum(-1).mean(-1)
    np.testing.assert_allclose(R.tracking_relative_body_pos(a, b), np.exp(-sq / 0.30 ** 2))
    np.testing.assert_allclose(R.tracking_body_linvel(a, b), np.exp(-sq / 1.50 ** 2))
    np.testing.assert_allclose(R.tracking_body_angvel(a, b), np.exp(-sq / 3.14 ** 2))
    qa = quat_from_rpy(rng.normal(size=(2, 14)) * 0.1, 0 * a[..., 0], 0 * a[..., 0])
    qb = quat_from_rpy(0 * a[..., 0], 0 * a[..., 0], 0 * a[..., 0])
    ang = 2 * np.arccos(np.clip(np.abs((qa * qb).sum(-1)), 0, 1))
    np.testing.assert_allclose(R.tracking_relative_body_ori(qa, qb), np.exp(-(ang ** 2).mean(-1) / 0.40 ** 2))


def test_vr_points_use_the_torso_offset_and_each_pose_in_its_own_anchor_frame():
    anchor = np.array([[2.0, 0.0, 0.7]])
    anchor_q = quat_from_rpy(np.array([0.0]), np.array([0.0]), np.array([math.pi / 2]))
    torso_q = quat_from_rpy(np.array([0.0]), np.array([math.pi / 2]), np.array([0.0]))  # pitch 90: +z -> +x
    torso = np.array([[2.0, 0.0, 1.0]])
    wrists = np.array([[[2.0, 1.0, 0.7], [2.0, -1.0, 0.7]]])
    pts = R.vr_points(torso, torso_q, wrists, anchor, anchor_q)
    # torso point: (2.5, 0, 1.0) world -> relative (0.5, 0, 0.3) -> anchor yaw 90: (0, -0.5, 0.3)
    np.testing.assert_allclose(pts[0, 0], [0.0, -0.5, 0.3], atol=1e-9)
    np.testing.assert_allclose(pts[0, 1], [1.0, 0.0, 0.0], atol=1e-9)
    # the same configuration moved rigidly gives the same local points: the term is 1
    shift_q = quat_from_rpy(np.array([0.0]), np.array([0.0]), np.array([0.4]))
    from softtrack.rotations import quat_apply

    move = lambda p: quat_apply(np.broadcast_to(shift_q, (*p.shape[:-1], 4)), p) + np.array([3.0, -1.0, 0.1])  # noqa: E731
    pts2 = R.vr_points(move(torso), quat_mul(shift_q, torso_q), move(wrists), move(anchor), quat_mul(shift_q, anchor_q))
    assert R.tracking_vr_5point_local(pts, pts2)[0] == pytest.approx(1.0, abs=1e-12)
    moved = pts2.copy()
    moved[0, 2] += [0.05, 0.0, 0.0]
    assert R.tracking_vr_5point_local(pts, moved)[0] == pytest.approx(math.exp(-(0.05 ** 2 / 3) / 0.10 ** 2))


def test_penalty_terms():
    a, p = np.zeros((1, 29)), np.zeros((1, 29))
    a[0, 3], p[0, 3] = 0.5, -0.25
    assert R.action_rate_l2(a, p)[0] == pytest.approx(0.75 ** 2)
    lo, hi = -np.ones(29), np.ones(29)
    q = np.zeros((1, 29))
    q[0, 0], q[0, 1] = 1.2, -1.05
    assert R.joint_limit(q, lo, hi)[0] == pytest.approx(0.2 + 0.05)  # excess, not squared
    w = np.array([[[1.0, 0, 0], [0, 2.5, 0]]])
    assert R.anti_shake_ang_vel(w)[0] == pytest.approx((0.0 + 1.0 ** 2) / 2)
    assert R.feet_acc(np.array([[3.0, -4.0, 0.0, 1.0]]))[0] == pytest.approx(26.0)
    host = np.array([[0.0, 6.0, 1.0, 7.0]])
    mat = np.array([[6.0, 6.0, 0.0, 0.0]])
    sel = np.array([True, True, True, False])
    assert R.undesired_contacts(host, mat, sel)[0] == 2  # bodies 0 and 1; body 1 counted once; 3 exempt


def test_total_is_scaled_weighted_sum_without_clipping():
    raw = {k: np.array([1.0, 0.0]) for k in R.WEIGHTS}
    total, weighted = R.total_reward(raw)
    positive = sum(w for w in R.WEIGHTS.values() if w > 0)
    # the report: the positive kernels sum to at most 6.5 per second, 0.13 per 20 ms step
    assert positive == pytest.approx(6.5)
    assert R.REWARD_SCALE * positive == pytest.approx(0.13)
    assert total[0] == pytest.approx(R.REWARD_SCALE * sum(R.WEIGHTS.values()))
    assert total[1] == 0.0
    raw = {k: np.zeros(1) for k in R.WEIGHTS}
    raw["joint_limit"] = np.array([1.0])
    total, _ = R.total_reward(raw)
    assert total[0] < 0  # a negative total is kept
    clipped, weighted_c = R.total_reward(raw, nonnegative=True)  # --env.rewards.nonnegative-total
    assert clipped[0] == 0.0 and weighted_c["joint_limit"][0] < 0  # the total is clipped, the logged terms are not
    raw["joint_limit"], raw["tracking_anchor_pos"] = np.array([0.01]), np.array([1.0])
    assert R.total_reward(raw)[0][0] > 0
    assert R.total_reward(raw, nonnegative=True)[0][0] == pytest.approx(R.total_reward(raw)[0][0])
    # section 7's twelve terms carry weight; the thirteenth (pelvis XY velocity, terrain_task only) is zero
    assert set(weighted) == set(R.WEIGHTS) and len(R.WEIGHTS) == 13
    assert [k for k, w in R.WEIGHTS.items() if w == 0] == ["tracking_pelvis_xy_vel"]


def test_alternative_profiles_are_section_7s_packages():
    """Section 7: compliance changes action rate -0.1 -> -0.03, ankle acceleration -2.5e-6 -> -5e-7 and
    removes anti-shake; terrain_task additionally sets relative body position 0.5 / width 0.4, relative
    orientation 0.5 / 0.6, local torso/wrist tracking 1.0 / 0.18, body lin/ang velocity 0.5 / 0.25,
    and adds pelvis XY velocity 1.0 / width 0.75. Everything else stays the recovery profile's."""
    base = R.RewardConfig()
    comp = R.RewardConfig(profile="compliance")
    task = R.RewardConfig(profile="terrain_task")
    changed = {k: v for k, v in comp.weight_dict().items() if v != base.weight_dict()[k]}
    assert changed == {"action_rate_l2": -0.03, "feet_acc": -5e-7, "anti_shake_ang_vel": 0.0}
    assert comp.widths == base.widths
    tw = task.weight_dict()
    assert {k: v for k, v in tw.items() if v != base.weight_dict()[k]} == {
        **changed, "tracking_relative_body_pos": 0.5, "tracking_relative_body_ori": 0.5,
        "tracking_vr_5point_local": 1.0, "tracking_body_linvel": 0.5, "tracking_body_angvel": 0.25,
        "tracking_pelvis_xy_vel": 1.0}
    assert (task.widths.body_pos, task.widths.body_ori, task.widths.vr_local, task.widths.pelvis_xy_vel) == (
        0.4, 0.6, 0.18, 0.75)
    assert task.widths.anchor_xy == base.widths.anchor_xy and task.widths.body_linvel == base.widths.body_linvel
    # a named profile with hand-set weights is refused; `custom` takes them
    with pytest.raises(ValueError, match="custom"):
        R.RewardConfig(profile="compliance", weights=R.RewardWeights(joint_limit=-5.0))
    assert R.RewardConfig(profile="custom", weights=R.RewardWeights(joint_limit=-5.0)).weights.joint_limit == -5.0
    # a resolved profile survives dataclasses.replace (config reloads)
    assert replace(task, anti_shake_threshold_radps=1.5) == task


def test_pelvis_xy_velocity_kernel_by_hand():
    v = np.array([[1.0, 0.0, 3.0], [0.0, 0.0, 0.0]])
    ref = np.array([[0.25, 0.5, -2.0], [0.0, 0.0, 1.0]])
    w = R.KernelWidths(pelvis_xy_vel=0.75)
    # |dv_xy|^2 = 0.75^2 + 0.5^2 = 0.8125; z ignored
    assert R.tracking_pelvis_xy_vel(v, ref, w) == pytest.approx([math.exp(-0.8125 / 0.5625), 1.0])


def test_default_profile_is_the_reports_terrain_recovery_table_term_by_term():
    """Section 7's table: every weight (negative terms included) and every kernel width."""
    cfg = R.RewardConfig()
    assert cfg.profile == "terrain_recovery"
    assert cfg.weight_dict() == {
        "tracking_anchor_pos": 0.5, "tracking_anchor_ori": 0.5, "tracking_relative_body_pos": 1.0,
        "tracking_relative_body_ori": 1.0, "tracking_body_linvel": 0.75, "tracking_body_angvel": 0.75,
        "tracking_vr_5point_local": 2.0, "action_rate_l2": -0.1, "joint_limit": -10.0,
        "undesired_contacts": -0.1, "anti_shake_ang_vel": -0.005, "feet_acc": -2.5e-6,
        "tracking_pelvis_xy_vel": 0.0}  # the report: "no explicit pelvis planar-velocity term"
    w = cfg.widths
    assert (w.anchor_xy, w.anchor_z, w.anchor_ori, w.body_pos, w.body_ori, w.body_linvel, w.body_angvel,
            w.vr_local) == (0.30, 0.45, 0.40, 0.30, 0.40, 1.50, 3.14, 0.10)
    assert cfg.anti_shake_threshold_radps == 1.5


def test_a_profile_changes_the_reward_it_computes():
    """A profile's widths and weights are the ones used: a wider anchor kernel raises that term, a
    zero weight removes it from the total."""
    s = {"anchor_pos": np.array([[0.2, 0.0, 0.8]]), "ref_anchor_pos": np.array([[0.0, 0.0, 0.8]])}
    wide = dataclasses.replace(R.KernelWidths(), anchor_xy=0.6)
    assert R.tracking_anchor_pos(s["anchor_pos"], s["ref_anchor_pos"], wide)[0] > \
        R.tracking_anchor_pos(s["anchor_pos"], s["ref_anchor_pos"])[0]
    raw = {k: np.array([1.0]) for k in R.WEIGHTS}
    cfg = R.RewardConfig(profile="custom", weights=dataclasses.replace(R.RewardWeights(), feet_acc=0.0))
    total, weighted = R.total_reward(raw, cfg.weight_dict())
    assert weighted["feet_acc"][0] == 0.0
    assert total[0] == pytest.approx(R.REWARD_SCALE * (sum(R.WEIGHTS.values()) - R.WEIGHTS["feet_acc"]))


PROFILE_FLAGS = {
    "terrain_recovery": [], "compliance": ["--env.rewards.profile", "compliance"],
    "terrain_task": ["--env.rewards.profile", "terrain_task"],
    "custom": ["--env.rewards.profile", "custom", "--env.rewards.weights.action-rate-l2", "-0.03"],
}


@pytest.mark.parametrize("profile", list(PROFILE_FLAGS))
def test_training_logs_the_weighted_terms_of_its_reward_profile(tmp_path, profile):
    """Two rollouts of `softtrack train` per profile (real MuJoCo, teacher, PPO): config.json records
    the profile's effective weights and widths, and every logged weighted term per step is
    0.02 x that profile's weight x the logged raw term per step."""
    import json

    from softtrack.cli import main

    out = tmp_path / "t"
    assert main(["train", "--soil", "rigid", "--rollouts", "2", "--envs", "1", "--env.families", "ground",
                 "--env.clips", "dev", *PROFILE_FLAGS[profile], "--out", str(out)]) == 0
    rec = json.loads((out / "config.json").read_text())["env"]["rewards"]
    want = R.RewardConfig(profile=profile) if profile != "custom" else R.RewardConfig(
        profile="custom", weights=R.RewardWeights(action_rate_l2=-0.03))
    assert rec["profile"] == profile and rec["weights"] == want.weight_dict()
    assert rec["widths"] == dataclasses.asdict(want.widths)
    lines = [json.loads(x) for x in (out / "train.jsonl").read_text().splitlines()]
    assert len(lines) == 2
    for ln in lines:
        assert set(ln["reward_terms_per_step"]) == set(want.weight_dict())
        for k, w in want.weight_dict().items():
            assert ln["reward_terms_per_step"][k] == pytest.approx(R.REWARD_SCALE * w * ln["raw_reward_terms_per_step"][k],
                                                                   rel=1e-9, abs=1e-15), k
        # the tracking kernels fired (not a vacuous zero == zero)
        assert ln["raw_reward_terms_per_step"]["tracking_anchor_pos"] > 0.1


def test_nonnegative_total_clips_the_environments_step_reward(teacher):
    """A real surrogate-soil step under a perturbed teacher: with --env.rewards.nonnegative-total the
    step reward is max(0, sum of the weighted terms); without it, the sum itself, negative ones included."""
    from softtrack.env.tracking_env import EnvConfig, TrackingEnv
    from softtrack.soil.config import SoilConfig
    from softtrack.teacher import BatchedTeacher

    act = BatchedTeacher(teacher).act
    rng = np.random.default_rng(1)
    seen_negative = False
    for clip in (False, True):
        cfg = EnvConfig(soil=SoilConfig(backend="surrogate"), families=("mud",),
                        rewards=R.RewardConfig(nonnegative_total=clip))
        env = TrackingEnv(cfg, 4, act, seed=2)
        for _ in range(30):
            r = env.step(env.obs["teacher_mean"] + 2.0 * rng.standard_normal((4, 29)))
            total = sum(r.terms.values())
            np.testing.assert_allclose(r.reward, np.maximum(total, 0.0) if clip else total, rtol=1e-12, atol=1e-15)
            seen_negative |= bool((total < 0).any())
    assert seen_negative  # the check saw negative totals, so clipping was exercised
