"""Teacher adapters (policy/teachers.py) on real files: both holosoma teachers from the pinned wheel,
and an ONNX file written by this test in mjlab's export convention (a small torch network exported
with mjlab's metadata keys, CSV-formatted as mjlab's exporter writes them)."""

from __future__ import annotations

import warnings

import numpy as np
import onnx
import pytest
import torch

from softtrack.policy.checkpoint import build_actor
from softtrack.policy.teachers import (
    TeacherInputError,
    holosoma_inference_wbt_config,
    load_teacher,
    tanh_head_bound,
)
from softtrack.robot import JOINT_NAMES, G1Spec
from softtrack.teacher import OBS_SIZE
from softtrack.teacher import OBS_SLICES as S

# Isaac Lab's interleaved G1 order (the report's native order): a joint order other than ours
ISAAC_ORDER = (
    "left_hip_pitch_joint", "right_hip_pitch_joint", "waist_yaw_joint", "left_hip_roll_joint",
    "right_hip_roll_joint", "waist_roll_joint", "left_hip_yaw_joint", "right_hip_yaw_joint", "waist_pitch_joint",
    "left_knee_joint", "right_knee_joint", "left_shoulder_pitch_joint", "right_shoulder_pitch_joint",
    "left_ankle_pitch_joint", "right_ankle_pitch_joint", "left_shoulder_roll_joint", "right_shoulder_roll_joint",
    "left_ankle_roll_joint", "right_ankle_roll_joint", "left_shoulder_yaw_joint", "right_shoulder_yaw_joint",
    "left_elbow_joint", "right_elbow_joint", "left_wrist_roll_joint", "right_wrist_roll_joint",
    "left_wrist_pitch_joint", "right_wrist_pitch_joint", "left_wrist_yaw_joint", "right_wrist_yaw_joint",
)
MJLAB_OBS = ("command", "motion_anchor_ori_b", "base_ang_vel", "joint_pos", "joint_vel", "actions")


def _csv(values, decimals=3):
    """mjlab's list_to_csv_str: numbers with 3 decimals, strings as they are."""
    return ",".join(f"{v:.{decimals}f}" if isinstance(v, (int, float)) else str(v) for v in values)


class _Exported(torch.nn.Module):
    """A normalizer + MLP with mjlab's exporter interface: (obs, time_step) -> actions, reference."""

    def __init__(self, n_in: int):
        super().__init__()
        g = torch.Generator().manual_seed(7)
        self.mean = torch.nn.Parameter(torch.randn(n_in, generator=g) * 0.1, requires_grad=False)
        self.std = torch.nn.Parameter(torch.rand(n_in, generator=g) + 0.5, requires_grad=False)
        self.net = torch.nn.Sequential(torch.nn.Linear(n_in, 32), torch.nn.ELU(), torch.nn.Linear(32, 29))
        self.joint_pos = torch.zeros(5, 29)

    def forward(self, x, time_step):
        t = torch.clamp(time_step.long().squeeze(-1), max=4)
        return self.net((x - self.mean) / self.std), self.joint_pos[t]


def write_mjlab_export(path, observation_names=MJLAB_OBS, joint_names=ISAAC_ORDER, stiffness_factor=1.5,
                       drop_key=None, n_in=None):
    ref = G1Spec()
    ours = [JOINT_NAMES.index(j) if j in JOINT_NAMES else 0 for j in joint_names]
    sizes = {"command": 58, "motion_anchor_ori_b": 6, "base_ang_vel": 3, "joint_pos": 29, "joint_vel": 29,
             "actions": 29, "motion_anchor_pos_b": 3, "base_lin_vel": 3}
    n_in = n_in or sum(sizes[t] for t in observation_names)
    model = _Exported(n_in)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(model, (torch.zeros(1, n_in), torch.zeros(1, 1)), str(path), input_names=["obs", "time_step"],
                          output_names=["actions", "joint_pos"], opset_version=11, dynamo=False)
    meta = {"run_path": "test/run", "joint_names": list(joint_names),
            "joint_stiffness": [stiffness_factor * ref.kp[i] for i in ours], "joint_damping": [ref.kd[i] for i in ours],
            "default_joint_pos": [ref.default_pos[i] for i in ours], "command_names": ["motion"],
            "observation_names": list(observation_names), "action_scale": [ref.action_scale[i] for i in ours]}
    if drop_key:
        meta.pop(drop_key)
    m = onnx.load(str(path))
    for k, v in meta.items():
        e = onnx.StringStringEntryProto()
        e.key, e.value = k, _csv(v) if isinstance(v, list) else str(v)
        m.metadata_props.append(e)
    onnx.save(m, str(path))
    return meta


@pytest.fixture(scope="module")
def mjlab_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("mjlab") / "policy.onnx"
    meta = write_mjlab_export(path)
    return path, meta


def test_holosoma_action_scale_and_pose_come_from_holosoma_inference_config():
    """The per-joint scale and default pose read from the pinned holosoma-inference config equal the
    report's 0.25 * effort / Kp and our default pose; both teachers' metadata gains equal ours."""
    cfg = holosoma_inference_wbt_config()
    ref = G1Spec()
    assert cfg["action_scales_by_effort_limit_over_p_gain"] is True
    order = [JOINT_NAMES.index(j) for j in cfg["dof_names"]]
    np.testing.assert_allclose(np.asarray(cfg["per_joint_action_scale"]), ref.action_scale[order],
                               rtol=1e-8)  # 4e-9: their armature digits
    np.testing.assert_allclose(np.asarray(cfg["default_dof_angles"]), ref.default_pos[order], atol=0)
    ppo = load_teacher("holosoma-ppo")
    assert ppo.convention == "holosoma" and ppo.registered and ppo.in_index is None and ppo.out_index is None
    assert ppo.drive is None, ppo.drive_note  # equal to the report's: the host is unchanged
    assert "report section 5.1" in ppo.info()["teacher_drive"]


def test_fastsac_action_scale_is_read_back_from_its_tanh_bounds():
    """holosoma's FastSAC bounds its tanh head at (range to the farther URDF limit) / action_scale:
    the shipped file's bounds give 1.0 rad per unit on every joint (holosoma-inference's wbt
    policy_action_scale), not the PPO teacher's 0.25 * effort / Kp; its gains are the report's."""
    import xml.etree.ElementTree as ET

    t = load_teacher("holosoma-fastsac")
    ref = G1Spec()
    assert t.drive is not None and t.in_index is None and t.out_index is None
    np.testing.assert_array_equal(np.array(t.drive.action_scale), np.ones(29))
    assert holosoma_inference_wbt_config()["policy_action_scale"] == 1.0
    np.testing.assert_allclose(np.array(t.drive.kp), ref.kp, rtol=1e-8)
    np.testing.assert_allclose(np.array(t.drive.kd), ref.kd, rtol=1e-8)
    np.testing.assert_array_equal(np.array(t.drive.default_pos), ref.default_pos)
    # independently: the bound of hip pitch is its range from the default pose to the farther limit
    init = {i.name: onnx.numpy_helper.to_array(i) for i in onnx.load(str(t.path)).graph.initializer}
    bound = next(v for k, v in init.items() if k.endswith("action_scale"))
    limit = next(j.find("limit") for j in ET.fromstring(t.session.metadata["robot_urdf"]).iter("joint")
                 if j.get("name") == "left_hip_pitch_joint")
    lo, hi, d = float(limit.get("lower")), float(limit.get("upper")), ref.default_pos[0]
    assert bound[0] == pytest.approx(max(abs(lo - d), abs(hi - d)), rel=1e-6)


@pytest.mark.parametrize("name", ["holosoma-ppo", "holosoma-fastsac"])
def test_the_tanh_bound_read_from_the_cache_equals_the_graph(name, tmp_path, monkeypatch):
    """The head bound is read from the ONNX graph once per file and then from the cache, keyed by the
    file's SHA256; a damaged or foreign entry is recomputed, not believed."""
    from softtrack import assets

    t = load_teacher(name)
    path, sha = t.session.path, t.session.sha256
    assert (assets.cache_root() / "teacher_heads" / f"{sha}.json").is_file() or "action_scale" in t.session.metadata
    monkeypatch.setattr(assets, "cache_root", lambda: tmp_path)
    direct = tanh_head_bound(path)  # no SHA256: always from the graph, nothing written
    entry = tmp_path / "teacher_heads" / f"{sha}.json"
    assert not entry.exists()
    first = tanh_head_bound(path, sha)  # from the graph, written to the cache
    assert entry.is_file()
    assert (direct is None) == (first is None) and (direct is None or np.array_equal(direct, first))
    cached = tanh_head_bound(path, sha)
    assert (direct is None) == (cached is None) and (direct is None or np.array_equal(direct, cached))
    entry.write_text('{"sha256": "someone else", "bound": [9.0]}')
    again = tanh_head_bound(path, sha)
    assert (direct is None) == (again is None) and (direct is None or np.array_equal(direct, again))
    assert "someone else" not in entry.read_text()


@pytest.mark.parametrize("name", ["holosoma-ppo", "holosoma-fastsac"])
def test_holosoma_mirror_matches_onnxruntime_and_residual_starts_bit_for_bit(name):
    t = load_teacher(name)
    obs = np.random.default_rng(3).standard_normal((16, OBS_SIZE)).astype(np.float32)
    ref = t.act(obs)
    module = t.torch_module()
    with torch.no_grad():
        mirror = module(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(mirror, ref, atol=1e-5, rtol=0)
    actor = build_actor(module)
    feats = torch.from_numpy(np.random.default_rng(4).standard_normal((16, 967)).astype(np.float32))
    with torch.no_grad():
        assert torch.equal(actor(torch.from_numpy(obs), feats), module(torch.from_numpy(obs)))


def test_fastsac_output_is_bounded_by_its_tanh_head():
    """FastSAC's actions are tanh(...) * its per-joint bound inside the file (not the env's scale)."""
    t = load_teacher("holosoma-fastsac")
    big = np.full((4, OBS_SIZE), 50.0, np.float32) * np.sign(np.random.default_rng(0).standard_normal((4, OBS_SIZE)))
    a = t.act(big.astype(np.float32))
    init = {i.name: onnx.numpy_helper.to_array(i) for i in onnx.load(str(t.path)).graph.initializer}
    bound = next(v for k, v in init.items() if k.endswith("action_scale"))
    assert (np.abs(a) <= bound + 1e-5).all()


def test_mjlab_export_maps_observation_and_action_element_by_element(mjlab_file):
    path, meta = mjlab_file
    t = load_teacher(str(path))
    assert t.convention == "mjlab" and not t.registered and t.joint_names == ISAAC_ORDER
    canon = np.arange(OBS_SIZE, dtype=np.float32)[None] + 1000.0  # each value names its column
    x = t.teacher_input(canon)[0]
    assert x.shape == (OBS_SIZE,)
    ours = [JOINT_NAMES.index(j) for j in ISAAC_ORDER]
    expected = []
    for term in MJLAB_OBS:  # built by hand from the canonical layout, term by term, joint by joint
        if term == "command":
            expected += [canon[0, S["motion_command"].start + i] for i in ours]
            expected += [canon[0, S["motion_command"].start + 29 + i] for i in ours]
        elif term == "motion_anchor_ori_b":
            expected += list(canon[0, S["motion_ref_ori_b"]])
        elif term == "base_ang_vel":
            expected += list(canon[0, S["base_ang_vel"]])
        else:
            key = {"joint_pos": "dof_pos", "joint_vel": "dof_vel", "actions": "actions"}[term]
            expected += [canon[0, S[key].start + i] for i in ours]
    np.testing.assert_array_equal(x, np.array(expected, np.float32))
    # actions: our joint i is the file's output column of the same joint name
    obs = np.random.default_rng(5).standard_normal((3, OBS_SIZE)).astype(np.float32)
    raw = t.session.act(t.teacher_input(obs))
    got = t.act(obs)
    for i, j in enumerate(JOINT_NAMES):
        np.testing.assert_array_equal(got[:, i], raw[:, ISAAC_ORDER.index(j)])
    with torch.no_grad():
        np.testing.assert_allclose(t.torch_module()(torch.from_numpy(obs)).numpy(), got, atol=1e-5, rtol=0)


def test_mjlab_drive_reaches_the_host_and_residual_starts_at_it(mjlab_file):
    from softtrack.host.mujoco_host import MujocoHost
    from softtrack.host.scene import SceneConfig

    path, meta = mjlab_file
    t = load_teacher(str(path))
    assert t.drive is not None and "own" in t.drive_note
    kp_meta = {j: float(f"{v:.3f}") for j, v in zip(ISAAC_ORDER, meta["joint_stiffness"])}
    np.testing.assert_allclose(np.array(t.drive.kp), [kp_meta[j] for j in JOINT_NAMES], rtol=0, atol=0)
    host = MujocoHost(1, SceneConfig(drive=t.drive))
    for i, j in enumerate(JOINT_NAMES):
        a = host.model.actuator(j).id
        assert host.model.actuator_gainprm[a, 0] == pytest.approx(kp_meta[j])
        assert host.robot.default_pos[i] == pytest.approx(float(f"{G1Spec().default_pos[i]:.3f}"))
    module = t.torch_module()
    actor = build_actor(module)
    obs = torch.from_numpy(np.random.default_rng(6).standard_normal((8, OBS_SIZE)).astype(np.float32))
    feats = torch.from_numpy(np.random.default_rng(7).standard_normal((8, 967)).astype(np.float32))
    with torch.no_grad():
        assert torch.equal(actor(obs, feats), module(obs))


@pytest.mark.parametrize("case, words", [
    ({"drop_key": "action_scale"}, "mjlab metadata lacks action_scale"),
    ({"observation_names": ("command", "motion_anchor_pos_b", "motion_anchor_ori_b", "base_lin_vel", "base_ang_vel",
                            "joint_pos", "joint_vel", "actions")}, "motion_anchor_pos_b, base_lin_vel (state estimation)"),
    ({"n_in": 150}, "add up to 154 values, the file takes 150"),
    ({"joint_names": ISAAC_ORDER[:-1] + ("tail_joint",)}, "not the G1's 29"),
])
def test_an_export_no_adapter_fits_is_refused_in_one_line(tmp_path, case, words):
    path = tmp_path / "bad.onnx"
    write_mjlab_export(path, **case)
    with pytest.raises(TeacherInputError) as e:
        load_teacher(str(path))
    assert words in str(e.value) and "\n" not in str(e.value)


def test_unknown_teacher_and_foreign_metadata_are_refused(tmp_path):
    with pytest.raises(TeacherInputError, match="neither a known teacher"):
        load_teacher("no-such-teacher")
    path = tmp_path / "plain.onnx"
    m = torch.nn.Linear(154, 29)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(m, (torch.zeros(1, 154),), str(path), input_names=["obs"], output_names=["actions"],
                          dynamo=False)
    with pytest.raises(TeacherInputError, match="fits no adapter"):
        load_teacher(str(path))


def test_clip_sets_are_per_teacher():
    """Each registered teacher's dev/reserved/train windows are over its own embedded motion, and the
    FastSAC file's windows follow the selection rule (recomputed here)."""
    from softtrack.motion.extract import load_embedded_clip
    from softtrack.motion.library import choose_windows, load_windows_document, resolve_clips

    clip = load_embedded_clip(teacher="holosoma-fastsac")
    doc = load_windows_document("holosoma-fastsac")
    assert doc["source"]["teacher_sha256"] == load_teacher("holosoma-fastsac").sha256
    assert {k: doc[k] for k in ("dev", "reserved", "train")} == choose_windows(clip)
    dev = resolve_clips(("dev",), "holosoma-fastsac")
    assert [c.name for c in dev] == [w["name"] for w in doc["dev"]]
    assert dev[0].num_frames != resolve_clips(("dev",))[0].num_frames or not np.array_equal(
        dev[0].joint_pos, resolve_clips(("dev",))[0].joint_pos)
    from softtrack.motion.clip import ClipError

    with pytest.raises(ClipError, match="no clip sets"):
        resolve_clips(("dev",), "/some/file.onnx")


def test_fastsac_teacher_tracks_its_reference_on_rigid_ground(tmp_path):
    """With its action scale read back from its bounds (1 rad per unit) the FastSAC teacher stands and
    tracks; with the PPO teacher's 0.25 * effort / Kp it fell within about a second (measured)."""
    import json

    from softtrack.eval.evaluate import EvaluateConfig, run_evaluation

    res = run_evaluation(EvaluateConfig(teacher="holosoma-fastsac", families=("ground",), clips=("dev:dev1_8s",),
                                        duration=4.0, out=tmp_path / "e"), progress=False)
    assert res["families"]["ground"]["task_failures"] == 0
    rec = json.loads((tmp_path / "e" / "evaluation.json").read_text())["policy"]
    assert rec["teacher"] == "holosoma-fastsac" and rec["teacher_sha256"] == load_teacher("holosoma-fastsac").sha256
    assert rec["teacher_convention"] == "holosoma" and "tanh bounds" in rec["teacher_drive"]


def test_train_and_evaluate_over_an_mjlab_export(mjlab_file, tmp_path):
    """The whole path with a teacher from a file: training over it records it (name, SHA256, drive),
    its start checkpoint evaluates exactly like the teacher itself, and another teacher is refused."""
    import json

    from softtrack.env.tracking_env import EnvConfig
    from softtrack.errors import InputError
    from softtrack.eval.evaluate import EvaluateConfig, run_evaluation
    from softtrack.motion.library import resolve_clips
    from softtrack.rl.config import TrainConfig
    from softtrack.rl.train import run_training
    from softtrack.soil.config import SoilConfig

    path, _ = mjlab_file
    clip = tmp_path / "dev1.npz"
    resolve_clips(("dev:dev1_8s",))[0].save(clip)
    out = tmp_path / "train"
    run_training(TrainConfig(teacher=str(path), rollouts=1, envs=2, out=out, checkpoint_every=1, profile="cpu",
                             env=EnvConfig(clips=(str(clip),), families=("ground",), soil=SoilConfig(backend="rigid"))),
                 progress=False)
    receipt = json.loads((out / "receipt.json").read_text())
    assert receipt["teacher_sha256"] == load_teacher(str(path)).sha256 and receipt["teacher_convention"] == "mjlab"
    assert json.loads((out / "config.json").read_text())["teacher"] == str(path)
    common = dict(teacher=str(path), families=("ground",), clips=(str(clip),), duration=1.0)
    a = run_evaluation(EvaluateConfig(policy="teacher", out=tmp_path / "t", **common), progress=False)
    b = run_evaluation(EvaluateConfig(policy=str(out / "checkpoints" / "start.pt"), out=tmp_path / "s", **common),
                       progress=False)
    assert a["families"]["ground"]["root_rmse_m"] == b["families"]["ground"]["root_rmse_m"]
    with pytest.raises(Exception, match="trained over teacher"):
        run_evaluation(EvaluateConfig(policy=str(out / "checkpoints" / "start.pt"), families=("ground",),
                                      clips=(str(clip),), duration=1.0, out=tmp_path / "x"), progress=False)
    with pytest.raises(InputError, match="no clip sets"):  # window sets belong to registered teachers
        run_evaluation(EvaluateConfig(policy="teacher", teacher=str(path), clips=("dev",), out=tmp_path / "y"),
                       progress=False)
