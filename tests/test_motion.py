"""Clip format, validation, the teacher's embedded reference, windows, phase sampling."""

import math

import numpy as np
import pytest

from softtrack.motion import library as L
from softtrack.motion.clip import ClipError, load_clip
from softtrack.robot import JOINT_NAMES


def _arrays(path):
    d = np.load(path)
    return {k: d[k] for k in d.files}


def test_holosoma_clips_load_as_they_are(holosoma_clip_path):
    from softtrack import assets

    for a in (assets.CLIP_LARGEBOX, assets.CLIP_CRAWL_SLOPE):
        clip = load_clip(assets.asset_path(a))
        raw = _arrays(assets.asset_path(a))
        assert clip.fps == 50.0
        assert clip.joint_pos.shape == (len(raw["joint_pos"]), 29)
        assert np.allclose(clip.root_pos, raw["joint_pos"][:, :3])  # root inside holosoma's joint_pos
        assert np.allclose(clip.root_quat, raw["joint_pos"][:, 3:7])


def test_joints_mapped_by_name(tmp_path, holosoma_clip_path):
    raw = _arrays(holosoma_clip_path)
    perm = np.random.default_rng(0).permutation(29)
    shuffled = dict(raw, joint_pos=np.concatenate([raw["joint_pos"][:, :7], raw["joint_pos"][:, 7:][:, perm]], 1),
                    joint_vel=np.concatenate([raw["joint_vel"][:, :6], raw["joint_vel"][:, 6:][:, perm]], 1),
                    joint_names=raw["joint_names"][perm])
    np.savez(tmp_path / "shuffled.npz", **shuffled)
    a, b = load_clip(holosoma_clip_path), load_clip(tmp_path / "shuffled.npz")
    assert np.array_equal(a.joint_pos, b.joint_pos) and np.array_equal(a.joint_vel, b.joint_vel)


def test_beyondmimic_layout_roundtrip(tmp_path, embedded_clip):
    w = embedded_clip.window(10.0, 2.0)
    w.save(tmp_path / "w.npz")  # joints-only joint_pos, root in body_pos_w (BeyondMimic/mjlab)
    back = load_clip(tmp_path / "w.npz")
    assert back.joint_pos.shape == (101, 29)
    assert np.array_equal(back.body_pos_w, w.body_pos_w)


def test_28_joints_named(tmp_path, holosoma_clip_path):
    raw = _arrays(holosoma_clip_path)
    bad = dict(raw, joint_pos=raw["joint_pos"][:, :-1], joint_vel=raw["joint_vel"][:, :-1],
               joint_names=raw["joint_names"][:-1])
    np.savez(tmp_path / "j28.npz", **bad)
    with pytest.raises(ClipError, match=r"28 joints.*right_wrist_yaw_joint"):
        load_clip(tmp_path / "j28.npz")


def test_nan_named(tmp_path, holosoma_clip_path):
    raw = _arrays(holosoma_clip_path)
    jp = raw["joint_pos"].copy()
    jp[17, 12] = np.nan
    np.savez(tmp_path / "nan.npz", **dict(raw, joint_pos=jp))
    with pytest.raises(ClipError, match=r"joint_pos contains NaN.*frame 17"):
        load_clip(tmp_path / "nan.npz")


@pytest.mark.parametrize("change,match", [
    (lambda r: r.pop("body_quat_w"), "missing keys"),
    (lambda r: r.update(fps=np.array([0])), "fps"),
    (lambda r: r.update(body_pos_w=r["body_pos_w"][:-1]), "body_pos_w has shape"),
])
def test_other_bad_clips(tmp_path, holosoma_clip_path, change, match):
    raw = _arrays(holosoma_clip_path)
    change(raw)
    np.savez(tmp_path / "bad.npz", **raw)
    with pytest.raises(ClipError, match=match):
        load_clip(tmp_path / "bad.npz")


def test_embedded_reference_matches_onnx(embedded_clip, teacher):
    c = embedded_clip
    assert c.num_frames == 6574 and c.fps == 50.0
    assert c.duration == pytest.approx(131.46)
    z = c.root_pos[:, 2]
    assert 0.40 < z.min() < 0.42 and 0.84 < z.max() < 0.86
    torso = c.body_index("torso_link")
    for t in (0, 1234, 6573):
        ref = teacher.embedded_reference(t)
        assert np.allclose(c.joint_pos[t], ref["joint_pos"], atol=1e-6)
        assert np.allclose(c.body_pos_w[t, torso], ref["ref_pos_xyz"], atol=1e-5)
        q = ref["ref_quat_xyzw"][[3, 0, 1, 2]]
        assert abs(abs(np.dot(c.body_quat_w[t, torso], q / np.linalg.norm(q))) - 1) < 1e-6
    # body velocities agree with finite differences of body positions
    k = c.body_index("left_wrist_yaw_link")
    fd = (c.body_pos_w[2:, k] - c.body_pos_w[:-2, k]) * c.fps / 2
    assert np.sqrt(np.mean((fd - c.body_lin_vel_w[1:-1, k]) ** 2)) < 0.05


def test_windows_file_follows_its_rule(embedded_clip):
    doc = L.load_windows_document()
    fresh = L.windows_document(embedded_clip)
    for s in L.WINDOW_SETS:
        assert doc[s] == fresh[s], s
    assert [w["duration_s"] for w in doc["dev"]] == [5.0, 8.0, 6.0]
    spans = [(w["start_s"], w["start_s"] + w["duration_s"]) for s in L.WINDOW_SETS for w in doc[s]]
    for i, (a0, a1) in enumerate(spans):
        for b0, b1 in spans[i + 1:]:
            assert a1 <= b0 or b1 <= a0, "windows overlap"
    # the first development window is the fastest 5 s window of the clip
    starts = np.arange(0, embedded_clip.duration - 5 + 1e-9, L.WINDOW_GRID_S)
    best = max(L.mean_planar_speed(embedded_clip, s, 5.0) for s in starts)
    assert doc["dev"][0]["mean_planar_speed_mps"] == pytest.approx(best, abs=1e-4)


def test_window_sets_load(embedded_clip):
    dev = L.window_set("dev", embedded_clip)
    assert [round(c.duration, 6) for c in dev] == [5.0, 8.0, 6.0]
    with pytest.raises(ClipError, match="unknown window set"):
        L.window_set("holdout", embedded_clip)


def test_one_window_by_name():
    one = L.resolve_clips(("dev:dev1_8s",))
    assert [c.name for c in one] == ["dev1_8s"] and round(one[0].duration, 6) == 8.0
    dev = {c.name: c for c in L.resolve_clips(("dev",))}
    assert np.array_equal(one[0].body_pos_w, dev["dev1_8s"].body_pos_w)
    with pytest.raises(ClipError, match="has no window 'dev9'; it has dev0_5s, dev1_8s, dev2_6s"):
        L.resolve_clips(("dev:dev9",))


def test_phase_sampling_formula():
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    for length in (0.5, 2.0, 7.3, 131.46):
        for _ in range(50):
            got = L.sample_start_frame(rng_a, length, 50.0)
            want = math.floor(rng_b.uniform() * max(length - 2.0, 0.0) * 50.0)
            assert got == want
            assert 0 <= got <= max(length - 2.0, 0.0) * 50.0
    assert all(L.sample_start_frame(np.random.default_rng(s), 1.9, 50.0) == 0 for s in range(20))


def test_future_frames():
    idx = L.future_frames(np.array([0, 100]), 50.0, np.array([1000, 120]))
    assert idx.shape == (2, 10)
    assert list(idx[0]) == [5 * k for k in range(1, 11)]
    assert idx[1].max() == 120 and list(idx[1][:4]) == [105, 110, 115, 120]
    assert tuple(JOINT_NAMES)  # joint order import sanity


def test_retimed_plays_the_motion_faster(embedded_clip):
    """`train@RATE`: frame k of the retimed clip is the original at k * rate frames, velocities
    scale with the rate, quaternions stay unit, the duration divides by the rate."""
    clip = embedded_clip.window(66.5, 8.0, name="w")
    assert clip.retimed(1.0) is clip
    fast = clip.retimed(2.0)
    assert fast.num_frames == (clip.num_frames - 1) // 2 + 1
    assert fast.duration == pytest.approx(clip.duration / 2)
    np.testing.assert_allclose(fast.joint_pos, clip.joint_pos[::2], atol=1e-12)
    np.testing.assert_allclose(fast.joint_vel, 2 * clip.joint_vel[::2], atol=1e-12)
    np.testing.assert_allclose(fast.body_lin_vel_w, 2 * clip.body_lin_vel_w[::2], atol=1e-12)
    np.testing.assert_allclose(fast.body_ang_vel_w, 2 * clip.body_ang_vel_w[::2], atol=1e-12)
    same = np.abs(np.sum(fast.body_quat_w * clip.body_quat_w[::2], axis=-1))  # q and -q are one orientation
    np.testing.assert_allclose(same, 1.0, atol=1e-9)
    mid = clip.retimed(1.5)  # frame 1 lies halfway between original frames 1 and 2
    np.testing.assert_allclose(mid.body_pos_w[1], (clip.body_pos_w[1] + clip.body_pos_w[2]) / 2, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(mid.body_quat_w, axis=-1), 1.0, atol=1e-12)
    q1, q2 = clip.body_quat_w[1], clip.body_quat_w[2]  # halfway, slerp is the normalised sum
    half = q1 + np.sign(np.sum(q1 * q2, axis=-1, keepdims=True)) * q2
    half /= np.linalg.norm(half, axis=-1, keepdims=True)
    np.testing.assert_allclose(np.abs(np.sum(mid.body_quat_w[1] * half, axis=-1)), 1.0, atol=1e-9)
    # the root's velocity is still the derivative of its position at the new timing
    root = mid.body_index("pelvis")
    fd = np.gradient(mid.body_pos_w[:, root], 1 / mid.fps, axis=0)
    assert np.abs(fd - mid.body_lin_vel_w[:, root]).mean() < 0.05 * np.abs(mid.body_lin_vel_w[:, root]).mean()
    assert L.mean_planar_speed(mid, 0.0, 5.0) == pytest.approx(1.5 * L.mean_planar_speed(clip, 0.0, 7.5), rel=0.02)
    assert mid.name == "w@1.5" and mid.source["retimed"] == {"parent": "w", "rate": 1.5}
    for bad in (0.1, 5.0, float("nan")):
        with pytest.raises(ClipError, match="playback rate"):
            clip.retimed(bad)
    with pytest.raises(ClipError, match="too few"):
        clip.window(0.0, 0.04).retimed(3.0)


def test_clip_spec_playback_rate(tmp_path, embedded_clip):
    odd = tmp_path / "take@2.npz"  # a file whose name holds an @ stays a file
    embedded_clip.window(0.0, 1.0).save(odd)
    assert L.resolve_clips((str(odd),))[0].num_frames == 51
    clips = L.resolve_clips(("dev:dev1_8s", "dev:dev1_8s@1.25"))
    assert [c.name for c in clips] == ["dev1_8s", "dev1_8s@1.25"]
    assert clips[1].duration == pytest.approx(clips[0].duration / 1.25, abs=0.02)
    assert [c.name for c in L.resolve_clips(("reserved@2",))] == ["reserved0_5s@2", "reserved1_8s@2", "reserved2_6s@2"]
    for bad in ("train@fast", str(tmp_path / "missing@2x.npz")):
        with pytest.raises(ClipError, match="is no file"):
            L.resolve_clips((bad,))
    with pytest.raises(ClipError, match="unique"):
        L.resolve_clips(("dev@1.5", "dev@1.5"))
