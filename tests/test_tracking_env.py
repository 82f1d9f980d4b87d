"""The batched training environment on the real G1/MuJoCo host, the ONNX teacher's torch mirror and
the surrogate soil: observation sizes, episode ends, truncation successor state, selective resets and
exact snapshots."""

from dataclasses import replace

import numpy as np
import pytest

from softtrack.env import observations as O
from softtrack.env.terminations import TerminationConfig
from softtrack.env.tracking_env import EnvConfig, TrackingEnv
from softtrack.soil.config import SoilConfig
from softtrack.teacher import BatchedTeacher, build_observation


@pytest.fixture(scope="module")
def teacher_mean(teacher):
    return BatchedTeacher(teacher).act


def test_observation_groups_have_the_documented_sizes_and_teacher_input(teacher_mean):
    env = TrackingEnv(EnvConfig(soil=SoilConfig(backend="rigid"), obs_noise=False), 3, teacher_mean, seed=0)
    env.step(env.obs["teacher_mean"])
    o = env.obs
    assert o["actor"].shape == (3, O.ACTOR_SIZE) and o["critic"].shape == (3, O.CRITIC_SIZE)
    assert o["teacher"].shape == (3, 154) and o["teacher_mean"].shape == (3, 29)
    assert o["actor"].dtype == np.float32 and o["critic"].dtype == np.float32


def test_teacher_input_matches_the_reference_builder(teacher_mean):
    from softtrack.robot import TEACHER_REF_BODY

    env = TrackingEnv(EnvConfig(soil=SoilConfig(backend="rigid"), obs_noise=False), 2, teacher_mean, seed=3)
    a = env.obs["teacher_mean"]
    env.step(a)
    st = env._read_state()
    rows = env._rows()
    torso = env.host.body_pose([env.host.body_id(TEACHER_REF_BODY)])[1][:, 0]
    ref_q = np.stack([env.clips[c].body_quat_w[f - env.refs.offset[c], env.clips[c].body_index(TEACHER_REF_BODY)]
                      for c, f in zip(env.clip_of, rows)])
    want = build_observation(a, st.ang_vel_b, st.joint_pos - env.robot.default_pos, st.joint_vel,
                             env.refs.command[rows, :29], env.refs.command[rows, 29:], torso, ref_q)
    np.testing.assert_allclose(env.obs["teacher"], want, atol=2e-6)
    # the actor's teacher-mean slot is the teacher's output on that input (clipped +-10)
    np.testing.assert_allclose(env.obs["actor"][:, 930:959], np.clip(teacher_mean(env.obs["teacher"]), -10, 10), atol=1e-6)


def test_reference_end_is_not_truncation_and_resets_only_that_environment(teacher_mean):
    from softtrack.motion.library import window_set

    dev = window_set("dev")
    short = dev[0].window(0.0, 0.3, name="short")  # 15 frames -> ends at step 14
    env = TrackingEnv(EnvConfig(soil=SoilConfig(backend="rigid"), phase_sampling=False, obs_noise=False, reset_noise=False), 2,
                      teacher_mean, seed=0, clips=[short])
    ends = []
    for k in range(short.num_frames - 1):
        r = env.step(env.obs["teacher_mean"])
        ends.append((r.reference_end.copy(), r.truncated.copy(), r.failed.copy()))
    ref_end, trunc, failed = ends[-1]
    assert ref_end.all() and not trunc.any() and not failed.any()
    assert not any(e[0].any() for e in ends[:-1])
    assert np.all(env.frame == 0)  # both restarted


def test_clips_at_a_playback_rate_end_sooner(teacher_mean):
    """--env.clips dev:dev0_5s@4: the environment plays the 5 s window in 1.24 s of robot time (the
    teacher falls at 4x, so the failure criteria are set out of reach)."""
    never = TerminationConfig(anchor_height_threshold_m=1e3, anchor_height_immediate_m=1e3,
                              anchor_ori_threshold_rad=3.1)
    cfg = EnvConfig(soil=SoilConfig(backend="rigid"), clips=("dev:dev0_5s@4",), phase_sampling=False, obs_noise=False,
                    reset_noise=False, terminations=never)
    env = TrackingEnv(cfg, 1, teacher_mean, seed=0)
    (clip,) = env.clips
    assert clip.name == "dev0_5s@4" and clip.num_frames == 63
    ends = [bool(env.step(env.obs["teacher_mean"]).reference_end[0]) for _ in range(clip.num_frames - 1)]
    assert ends[-1] and not any(ends[:-1])


def test_time_limit_truncates_with_a_pre_reset_successor_observation(teacher_mean):
    cfg = EnvConfig(soil=SoilConfig(backend="rigid"), phase_sampling=False, obs_noise=False, reset_noise=False,
                    terminations=TerminationConfig(episode_time_limit_s=0.1))
    env = TrackingEnv(cfg, 2, teacher_mean, seed=0)
    for _ in range(4):
        r = env.step(env.obs["teacher_mean"])
        assert not r.truncated.any() and r.terminal_critic is None
    hist_before = env._clean_history.state()
    r = env.step(env.obs["teacher_mean"])  # step 5 = 0.1 s
    assert r.truncated.all() and not r.reference_end.any() and not r.failed.any()
    term = r.terminal_critic
    assert term.shape == (2, O.CRITIC_SIZE) and np.isfinite(term).all()
    # the successor's history: the live history advanced by one sample (oldest dropped), not a reset one
    sl = O.CRITIC_SLICES["history"]
    old = hist_before["terms"]["joint_pos"]  # (2, 10, 29)
    jp = term[:, sl][:, 60:350].reshape(2, 10, 29)
    np.testing.assert_allclose(jp[:, :-1], np.clip(old[:, 1:], -10, 10), atol=1e-6)
    # the post-reset observation is a different state (the episode restarted at frame 0)
    assert not np.allclose(term, env.obs["critic"]) and np.all(env.frame == 0)


def test_snapshot_restore_continues_identically_on_surrogate_soil(teacher_mean):
    cfg = EnvConfig(soil=SoilConfig(backend="surrogate"), families=("sand", "mud"))
    a = TrackingEnv(cfg, 2, teacher_mean, seed=4)
    rng = np.random.default_rng(0)
    acts = [a.obs["teacher_mean"] + 0.1 * rng.normal(size=(2, 29)) for _ in range(12)]
    for x in acts[:5]:
        a.step(x)
    snap = a.snapshot()
    for x in acts[5:]:
        a.step(x)
    b = TrackingEnv(cfg, 2, teacher_mean, seed=4)  # a resume rebuilds from the same config (same tiles)
    for x in acts[:3]:
        b.step(-x)  # somewhere else entirely
    b.restore(snap)
    for x in acts[5:]:
        b.step(x)
    for k in ("actor", "critic", "teacher"):
        np.testing.assert_array_equal(a.obs[k], b.obs[k])
    assert np.array_equal(a.coupling.soil.height, b.coupling.soil.height)


def test_soil_contact_feeds_the_undesired_contact_term_and_material_force(teacher_mean):
    cfg = EnvConfig(soil=SoilConfig(backend="surrogate"), families=("sand",), obs_noise=False)
    env = TrackingEnv(cfg, 1, teacher_mean, seed=0)
    peaks = []
    for _ in range(10):
        env.step(env.obs["teacher_mean"])
        peaks.append(env.coupling.material_peak[0, env.foot_ids].max())
    assert max(peaks) > 5.0  # the feet press on the sand
    assert not env.contact_selected[env.foot_ids].any()  # but the feet are exempt from the penalty
    assert env.obs["critic"][0, O.CRITIC_SLICES["foot_material_force"]].max() > 0


def test_bad_family_is_refused(teacher_mean):
    from softtrack.terrain.families import UnknownFamilyError

    with pytest.raises(UnknownFamilyError):
        TrackingEnv(replace(EnvConfig(), families=("lava",)), 1, teacher_mean)
