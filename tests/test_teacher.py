"""Teacher: pinned file, observation layout, PyTorch mirror parity with onnxruntime."""

import numpy as np
import pytest
import torch

from softtrack import assets
from softtrack.env.reference import EnvTask
from softtrack.eval.policies import TeacherPolicy
from softtrack.eval.rollout import TrackingRunner
from softtrack.hashing import sha256_file
from softtrack.rotations import quat_from_rpy, quat_to_matrix
from softtrack.teacher import (
    OBS_SLICES,
    build_observation,
    motion_ref_ori_b,
    tensor_digest,
    torch_teacher_from_onnx,
)


def test_file_is_pinned(teacher):
    assert sha256_file(teacher.path) == assets.asset_sha256(assets.TEACHER_PPO)
    teacher.verify_unchanged()


def test_observation_layout():
    n = 2
    parts = dict(prev_action=np.full((n, 29), 1.0), base_ang_vel_b=np.full((n, 3), 2.0),
                 joint_pos_rel=np.full((n, 29), 3.0), joint_vel=np.full((n, 29), 4.0),
                 ref_joint_pos=np.full((n, 29), 5.0), ref_joint_vel=np.full((n, 29), 6.0))
    q = np.tile([1.0, 0, 0, 0], (n, 1))
    obs = build_observation(**parts, robot_torso_quat=q, ref_torso_quat=q)
    assert obs.shape == (n, 154)
    for key, val in (("actions", 1), ("base_ang_vel", 2), ("dof_pos", 3), ("dof_vel", 4)):
        assert np.all(obs[:, OBS_SLICES[key]] == val), key
    assert np.all(obs[:, 90:119] == 5) and np.all(obs[:, 119:148] == 6)
    assert np.allclose(obs[:, 148:154], [1, 0, 0, 1, 0, 0])
    big = build_observation(**dict(parts, prev_action=np.full((n, 29), 500.0)), robot_torso_quat=q, ref_torso_quat=q)
    assert big[:, :29].max() == 100.0


def test_motion_ref_ori_b_is_relative_rotation():
    robot = quat_from_rpy(0.1, -0.2, 0.7)[None]
    ref = quat_from_rpy(-0.3, 0.05, 1.9)[None]
    R = quat_to_matrix(robot)[0].T @ quat_to_matrix(ref)[0]
    assert np.allclose(motion_ref_ori_b(robot, ref)[0], [R[0, 0], R[0, 1], R[1, 0], R[1, 1], R[2, 0], R[2, 1]])
    # the same relative rotation seen from a yawed world is unchanged
    yaw = quat_from_rpy(0, 0, 1.0)[None]
    from softtrack.rotations import quat_mul
    assert np.allclose(motion_ref_ori_b(quat_mul(yaw, robot), quat_mul(yaw, ref)), motion_ref_ori_b(robot, ref))


def test_runner_observation_matches_reference_builder(teacher, embedded_clip):
    clip = embedded_clip.window(20.0, 2.0)
    r = TrackingRunner([EnvTask("ground", clip)], TeacherPolicy(teacher))
    for _ in range(5):
        r.step()
    h = r.host
    st = h.state()
    torso = h.datas[0].xquat[h.body_id("torso_link")][None]
    f = r.frame[0]
    want = build_observation(r.prev_action, h.local_ang_vel(), st.joint_pos - h.robot.default_pos, st.joint_vel,
                             clip.joint_pos[f][None], clip.joint_vel[f][None], torso,
                             clip.body_quat_w[f, clip.body_index("torso_link")][None])
    assert np.allclose(r.observation(), want, atol=1e-5)


def test_torch_mirror_matches_onnxruntime(teacher, embedded_clip):
    recorded = []

    def policy(inp):
        recorded.append(np.array(inp.teacher, np.float32))
        return teacher.act(inp.teacher)

    r = TrackingRunner([EnvTask("ground", embedded_clip.window(40.0, 3.0))], policy)
    r.run(1.0)
    obs = np.concatenate(recorded)
    mirror = torch_teacher_from_onnx(teacher.path)
    before = tensor_digest(mirror)
    with torch.no_grad():
        got = mirror(torch.from_numpy(obs)).numpy()
    want = np.concatenate([teacher.act(o[None]) for o in obs])
    assert np.abs(got - want).max() <= 1e-5
    assert tensor_digest(mirror) == before
    assert not any(p.requires_grad for p in mirror.parameters())
    # the mirror is batched: one call for all rows
    assert got.shape == (len(obs), 29)


def test_the_mirror_built_from_the_cached_graph_is_the_mirror_built_from_the_file(teacher, tmp_path, monkeypatch):
    """The obs -> actions path is read from the ONNX graph once per file and cached by its SHA256; the mirror
    built from the cache has the same tensors and outputs bit for bit; a foreign entry is not believed."""
    from softtrack import assets

    monkeypatch.setattr(assets, "cache_root", lambda: tmp_path)
    direct = torch_teacher_from_onnx(teacher.path)  # no SHA256: from the graph, nothing cached
    entry = tmp_path / "teacher_graphs" / f"{teacher.sha256}.npz"
    assert not entry.exists()
    first = torch_teacher_from_onnx(teacher.path, teacher.sha256)  # from the graph, cached
    assert entry.is_file()
    cached = torch_teacher_from_onnx(teacher.path, teacher.sha256)  # from the cache
    x = torch.from_numpy(np.random.default_rng(1).standard_normal((16, 154)).astype(np.float32))
    with torch.no_grad():
        assert torch.equal(direct(x), first(x)) and torch.equal(direct(x), cached(x))
    assert tensor_digest(direct) == tensor_digest(cached)
    import io
    import json

    buf = io.BytesIO()
    np.savez(buf, meta=np.array(json.dumps({"sha256": "someone else", "consts": [], "steps": []})))
    entry.write_bytes(buf.getvalue())
    again = torch_teacher_from_onnx(teacher.path, teacher.sha256)  # recomputed, the entry replaced
    with torch.no_grad():
        assert torch.equal(direct(x), again(x))
    with np.load(entry) as z:
        assert json.loads(str(z["meta"]))["sha256"] == teacher.sha256


def test_integrity_error_on_changed_file(teacher, tmp_path, monkeypatch):
    import shutil

    from softtrack.teacher import TeacherIntegrityError

    fake = tmp_path / "t.onnx"
    shutil.copy(teacher.path, fake)
    t = object.__new__(type(teacher))
    t.path, t.sha256 = fake, teacher.sha256
    t.verify_unchanged()
    fake.write_bytes(fake.read_bytes() + b"x")
    with pytest.raises(TeacherIntegrityError):
        t.verify_unchanged()


def test_batched_teacher_matches_onnx_rows(teacher):
    from softtrack.teacher import BatchedTeacher

    obs = np.random.default_rng(3).normal(scale=0.5, size=(16, 154)).astype(np.float32)
    got = BatchedTeacher(teacher).act(obs)
    want = np.concatenate([teacher.act(o[None]) for o in obs])
    assert got.shape == (16, 29) and np.abs(got - want).max() <= 1e-5
