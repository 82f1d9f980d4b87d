"""The GEAR-SONIC adapter (policy/sonic.py) without the weights: encoder and decoder files written here with the
deployment's input and output names and widths (random weights), run through the real adapter and
`softtrack evaluate`; each observation term checked against a computation written here from the deployment
reference's description (docs/teachers.md), not from the adapter's code.

Mutations tried by hand, each failing test_every_term_reaches_the_files_as_the_deployment_reference_builds_it:
the reference frames at stride 1 instead of the configuration's 5; the joints in our (MuJoCo) order instead of
IsaacLab's; the anchor orientation in the world frame (the robot's pelvis left out) and with the robot's heading
only on the release layout; the decoder's histories newest first; a new episode's history zero-padded; the
gravity direction without its corruption; the action left in IsaacLab order.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from softtrack.robot import JOINT_NAMES

ISAACLAB = ("left_hip_pitch", "right_hip_pitch", "waist_yaw", "left_hip_roll", "right_hip_roll", "waist_roll",
            "left_hip_yaw", "right_hip_yaw", "waist_pitch", "left_knee", "right_knee", "left_shoulder_pitch",
            "right_shoulder_pitch", "left_ankle_pitch", "right_ankle_pitch", "left_shoulder_roll",
            "right_shoulder_roll", "left_ankle_roll", "right_ankle_roll", "left_shoulder_yaw", "right_shoulder_yaw",
            "left_elbow", "right_elbow", "left_wrist_roll", "right_wrist_roll", "left_wrist_pitch",
            "right_wrist_pitch", "left_wrist_yaw", "right_wrist_yaw")
"""IsaacLab's G1 joint order, as the deployment reference's g1.py body list gives it (written out here)."""
IL = np.array([JOINT_NAMES.index(n + "_joint") for n in ISAACLAB])  # our index of IsaacLab joint i

DECODER = ["token_state", "his_base_angular_velocity_10frame_step1", "his_body_joint_positions_10frame_step1",
           "his_body_joint_velocities_10frame_step1", "his_last_actions_10frame_step1", "his_gravity_dir_10frame_step1"]
ENCODERS = {
    "release": (["encoder_mode_4", "motion_joint_positions_10frame_step5", "motion_joint_velocities_10frame_step5",
                 "motion_root_z_position_10frame_step5", "motion_root_z_position", "motion_anchor_orientation",
                 "motion_anchor_orientation_10frame_step5", "motion_joint_positions_lowerbody_10frame_step5",
                 "motion_joint_velocities_lowerbody_10frame_step5", "vr_3point_local_target",
                 "vr_3point_local_orn_target", "smpl_joints_10frame_step1", "smpl_anchor_orientation_10frame_step1",
                 "motion_joint_positions_wrists_10frame_step1"],
                ["encoder_mode_4", "motion_joint_positions_10frame_step5", "motion_joint_velocities_10frame_step5",
                 "motion_anchor_orientation_10frame_step5"], 1762),
    "low_latency": (["encoder_mode_4", "motion_joint_positions_10frame_step1", "motion_joint_velocities_10frame_step1",
                     "motion_anchor_orientation_10frame_step1", "motion_anchor_orientation",
                     "motion_joint_positions_lowerbody_10frame_step1", "motion_joint_velocities_lowerbody_10frame_step1",
                     "vr_3point_local_target", "vr_3point_local_orn_target", "smpl_joints_4frame_step1",
                     "smpl_anchor_orientation_4frame_step1", "motion_joint_positions_wrists_4frame_step1"],
                    ["encoder_mode_4", "motion_joint_positions_10frame_step1", "motion_joint_velocities_10frame_step1",
                     "motion_anchor_orientation_10frame_step1"], 1247),
    "sonic_v1_1": (["encoder_mode_4", "motion_joint_positions_10frame_step5", "motion_joint_velocities_10frame_step5",
                    "motion_anchor_orientation_heading_10frame_step5", "motion_anchor_orientation_heading",
                    "motion_joint_positions_lowerbody_10frame_step5", "motion_joint_velocities_lowerbody_10frame_step5",
                    "vr_3point_local_target", "vr_3point_local_orn_target", "smpl_joints_10frame_step1",
                    "smpl_anchor_orientation_heading_10frame_step1", "motion_joint_positions_wrists_10frame_step1"],
                   ["encoder_mode_4", "motion_joint_positions_10frame_step5", "motion_joint_velocities_10frame_step5",
                    "motion_anchor_orientation_heading_10frame_step5"], 1751),
}


def _mlp(path, n_in, n_out, in_name, out_name, seed, gain=0.05, batch=1):
    """An ONNX file x -> gain * tanh(x W + b), random weights, fixed batch 1 as SONIC exports."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(seed)
    w = numpy_helper.from_array((rng.standard_normal((n_in, n_out)) / np.sqrt(n_in)).astype(np.float32), "W")
    b = numpy_helper.from_array(rng.standard_normal(n_out).astype(np.float32) * 0.1, "B")
    g = numpy_helper.from_array(np.array(gain, np.float32), "G")
    nodes = [helper.make_node("MatMul", [in_name, "W"], ["xw"]), helper.make_node("Add", ["xw", "B"], ["z"]),
             helper.make_node("Tanh", ["z"], ["t"]), helper.make_node("Mul", ["t", "G"], [out_name])]
    graph = helper.make_graph(nodes, path.stem, [helper.make_tensor_value_info(in_name, TensorProto.FLOAT, [batch, n_in])],
                              [helper.make_tensor_value_info(out_name, TensorProto.FLOAT, [batch, n_out])], [w, b, g])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(path))


def write_sonic(d, layout="release", enc_in="obs_dict", dec_out="action", dec_width=994, act=29):
    import yaml

    enc, g1, n = ENCODERS[layout]
    d.mkdir(parents=True, exist_ok=True)
    cfg = {"observations": [{"name": x, "enabled": True} for x in DECODER],
           "encoder": {"dimension": 64, "encoder_observations": [{"name": x, "enabled": True} for x in enc],
                       "encoder_modes": [{"name": "g1", "mode_id": 0, "required_observations": g1},
                                         {"name": "smpl", "mode_id": 2, "required_observations": ["encoder_mode_4"]}]}}
    (d / "observation_config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    _mlp(d / "model_encoder.onnx", n, 64, enc_in, "encoded_tokens", 1, gain=1.0)
    _mlp(d / "model_decoder.onnx", dec_width, act, "obs_dict", dec_out, 2)
    return d


@pytest.fixture(scope="module")
def sonic_dir(tmp_path_factory):
    return write_sonic(tmp_path_factory.mktemp("sonic") / "release")


def test_layouts_are_detected_and_named(tmp_path):
    from softtrack.policy.sonic import load_sonic

    for layout in ENCODERS:
        t = load_sonic(f"sonic:{write_sonic(tmp_path / layout, layout)}")
        assert t.layout == layout and t.config.encoder_size == ENCODERS[layout][2] and t.config.decoder_size == 994
        assert set(t.info()["teacher_files"]) == {"model_encoder.onnx", "model_decoder.onnx", "observation_config.yaml"}


def test_files_that_do_not_fit_are_refused_in_one_line(tmp_path):
    from softtrack.policy.sonic import SonicInputError, load_sonic

    cases = {"encoder input named obs": dict(enc_in="obs"), "decoder returns actions": dict(dec_out="actions"),
             "decoder 993 wide": dict(dec_width=993), "28 actions": dict(act=28)}
    for i, (what, kw) in enumerate(cases.items()):
        d = write_sonic(tmp_path / f"bad{i}", **kw)
        with pytest.raises(SonicInputError) as e:
            load_sonic(f"sonic:{d}")
        assert "\n" not in str(e.value), what
    d = write_sonic(tmp_path / "nocfg")
    (d / "observation_config.yaml").unlink()
    with pytest.raises(SonicInputError, match="missing observation_config.yaml"):
        load_sonic(f"sonic:{d}")
    with pytest.raises(SonicInputError, match="no such folder"):
        load_sonic(f"sonic:{tmp_path / 'nowhere'}")


def test_the_drive_is_sonics_own_armature_rule():
    """kp = armature (2 pi 10)^2, kd = 2 * 2 * armature (2 pi 10), scale = 0.25 effort / kp, the 7520-22 at the hip
    pitch (policy_parameters.hpp): computed here from the published armatures."""
    from softtrack.policy.sonic import sonic_drive

    w = 2 * np.pi * 10
    d = sonic_drive()
    hp = JOINT_NAMES.index("left_hip_pitch_joint")
    assert d.kp[hp] == pytest.approx(0.025101925 * w * w, rel=1e-8) and d.action_scale[hp] == pytest.approx(
        0.25 * 139 / (0.025101925 * w * w), rel=1e-8)
    ank = JOINT_NAMES.index("right_ankle_roll_joint")
    assert d.kp[ank] == pytest.approx(2 * 0.003609725 * w * w, rel=1e-8)
    assert d.kd[ank] == pytest.approx(2 * 4 * 0.003609725 * w, rel=1e-8)
    assert d.action_scale[ank] == pytest.approx(0.25 * 25 / (0.003609725 * w * w), rel=1e-8)
    assert d.default_pos[JOINT_NAMES.index("right_shoulder_roll_joint")] == -0.2


class _Recording:
    def __init__(self, session):
        self.session, self.feeds, self.outs = session, [], []

    def run(self, names, feeds):
        out = self.session.run(names, feeds)
        self.feeds.append(feeds["obs_dict"].copy())
        self.outs.append(out[0].copy())
        return out


def _state(rng, n):
    from softtrack.teacher import OBS_SIZE

    q = Rotation.random(n, random_state=rng.integers(1 << 30)).as_quat(scalar_first=True)
    qpos = np.concatenate([rng.standard_normal((n, 3)), q, rng.standard_normal((n, 29))], axis=1)
    return qpos, rng.standard_normal((n, OBS_SIZE)).astype(np.float32), rng.standard_normal((n, 3)) * 0.05


@pytest.mark.parametrize("layout", ["release", "sonic_v1_1"])
def test_every_term_reaches_the_files_as_the_deployment_reference_builds_it(tmp_path, layout):
    from softtrack.env.reference import ReferenceBank
    from softtrack.eval.policies import PolicyInput, TeacherPolicy, observe_teacher
    from softtrack.motion.library import resolve_clips
    from softtrack.policy.sonic import load_sonic
    from softtrack.teacher import OBS_SLICES as S

    teacher = load_sonic(f"sonic:{write_sonic(tmp_path / layout, layout)}")
    teacher.encoder, teacher.decoder = _Recording(teacher.encoder), _Recording(teacher.decoder)
    refs = ReferenceBank(resolve_clips(("dev:dev0_5s", "dev:dev1_8s")))
    policy, view = TeacherPolicy(teacher), teacher.observer(2)

    def call(inp):  # as the evaluation loop does: the teacher's view builds its input, then the policy acts
        inp.teacher_input = observe_teacher(view, inp)
        return policy(inp)

    rng = np.random.default_rng(4)
    rows = np.array([refs.offset[0] + 10, refs.offset[1] + refs.last[1] - 12])  # env 1 runs past its clip's end
    steps, actions = [], []
    for t in range(3):
        qpos, obs, noise = _state(rng, 2)
        inp = PolicyInput(obs, noise, qpos, np.zeros((2, 35)), refs, rows + t, np.zeros((2, 3)))
        actions.append(call(inp))
        steps.append((qpos, obs, noise, rows + t))
    step5 = 5
    heading = layout == "sonic_v1_1"
    anchor0 = 601 if layout == "release" else 584
    for t, (qpos, obs, noise, r) in enumerate(steps):
        for e in range(2):
            enc = teacher.encoder.feeds[2 * t + e][0]
            want = np.zeros_like(enc)
            robot = Rotation.from_quat(qpos[e, 3:7], scalar_first=True)
            if heading:
                robot = Rotation.from_euler("z", robot.as_euler("ZYX")[0])
            for k in range(10):
                f = min(r[e] + step5 * k, refs.offset[e] + refs.last[e])
                want[4 + 29 * k:4 + 29 * (k + 1)] = refs.command[f, IL]
                want[294 + 29 * k:294 + 29 * (k + 1)] = refs.command[f, 29 + IL]
                rel = (robot.inv() * Rotation.from_quat(refs.root_quat[f], scalar_first=True)).as_matrix()
                want[anchor0 + 6 * k:anchor0 + 6 * (k + 1)] = rel[:, :2].reshape(-1)
            np.testing.assert_allclose(enc, want, atol=2e-6, err_msg=f"{layout} encoder, step {t}, env {e}")
            dec = teacher.decoder.feeds[2 * t + e][0]
            np.testing.assert_array_equal(dec[:64], teacher.encoder.outs[2 * t + e][0])  # the token
            for start, width, value in ((64, 3, lambda s: s[1][e, S["base_ang_vel"]]),
                                        (94, 29, lambda s: s[1][e, S["dof_pos"]][IL]),
                                        (384, 29, lambda s: s[1][e, S["dof_vel"]][IL]),
                                        (674, 29, lambda s: s[1][e, S["actions"]][IL]),
                                        (964, 3, lambda s: Rotation.from_quat(s[0][e, 3:7], scalar_first=True).inv()
                                         .apply([0.0, 0.0, -1.0]) + s[2][e])):
                block = dec[start:start + 10 * width].reshape(10, width)
                for k in range(10):  # oldest first; before the episode's first tick, its first tick repeated
                    src = steps[max(0, t - 9 + k)]
                    np.testing.assert_allclose(block[k], value(src), atol=1e-6,
                                               err_msg=f"decoder block at {start}, frame {k}, step {t}, env {e}")
            raw = teacher.decoder.outs[2 * t + e][0]
            np.testing.assert_array_equal(actions[t][e, IL], raw)  # IsaacLab joint i -> our joint IL[i]
    # a new episode starts its history again
    view.reset([1])
    qpos, obs, noise = _state(rng, 2)
    call(PolicyInput(obs, noise, qpos, np.zeros((2, 35)), refs, rows, np.zeros((2, 3))))
    block = teacher.decoder.feeds[-1][0][94:94 + 290].reshape(10, 29)
    np.testing.assert_allclose(block, np.repeat(obs[1, S["dof_pos"]][IL][None], 10, 0), atol=1e-6)


def test_evaluate_runs_the_written_files_and_names_them(sonic_dir, tmp_path, capsys):
    from softtrack.cli import main

    out = tmp_path / "ev"
    code = main(["evaluate", "--teacher", f"sonic:{sonic_dir}", "--families", "ground", "sand", "--duration", "2",
                 "--soil", "surrogate", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 0, err[-2000:]
    cfg = json.loads((out / "config.json").read_text())
    ident = cfg["teacher_identity"]
    assert ident["teacher_layout"] == "release" and ident["teacher_convention"] == "sonic"
    from softtrack.hashing import sha256_file

    assert ident["teacher_files"] == {f: sha256_file(sonic_dir / f) for f in
                                      ("model_encoder.onnx", "model_decoder.onnx", "observation_config.yaml")}
    ev = json.loads((out / "evaluation.json").read_text())
    assert ev["policy"]["teacher_convention"] == "sonic" and set(ev["families"]) == {"ground", "sand"}
    assert sum(f["robot_seconds"] for f in ev["families"].values()) > 0


def test_assets_checks_a_folder_and_export_refuses_sonic(sonic_dir, tmp_path, capsys):
    from softtrack.cli import main

    assert main(["assets", "--sonic", str(sonic_dir)]) == 0
    out = capsys.readouterr().out
    assert "layout release" in out and "obs_dict [1, 1762]" in out and "action [1, 29]" in out
    assert main(["assets", "--sonic", str(tmp_path / "none")]) == 2
    assert "no such folder" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "x.pt"), "--teacher", f"sonic:{sonic_dir}",
                 "--out", str(tmp_path / "x.onnx")]) == 2
    assert "not in it" in capsys.readouterr().err and not (tmp_path / "x.onnx").exists()


def _view_inputs(teacher, n=3, steps=4, seed=9):
    """The teacher's own input over a few recorded states, built by its view as the loops build it."""
    from softtrack.env.reference import ReferenceBank
    from softtrack.eval.policies import PolicyInput, observe_teacher
    from softtrack.motion.library import resolve_clips

    refs = ReferenceBank(resolve_clips(("dev",))[:n])
    view, rng, out = teacher.observer(n), np.random.default_rng(seed), []
    for t in range(steps):
        qpos, obs, noise = _state(rng, n)
        out.append(observe_teacher(view, PolicyInput(obs, noise, qpos, np.zeros((n, 35)), refs,
                                                     refs.offset + 3 * t, np.zeros((n, 3)))))
    return np.concatenate(out)


def test_the_pytorch_mirror_computes_what_the_onnx_sessions_compute(sonic_dir):
    """SONIC's two files interpreted in PyTorch (residual training, distillation) give the actions of its ONNX
    sessions (one row at a time, as the files take batch 1) for a whole batch of its view's inputs, in our joint
    order (mutations tried: the mirror's actions left in IsaacLab order; the token taken from the first 64 inputs
    instead of the encoder)."""
    import torch

    from softtrack.policy.sonic import load_sonic

    teacher = load_sonic(f"sonic:{sonic_dir}")
    x = _view_inputs(teacher)
    assert x.shape == (12, teacher.observation_size) and teacher.observation_size == 1762 + 930
    with torch.no_grad():
        mirror = teacher.torch_module()(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(mirror, teacher.act(x), atol=2e-6)
    assert np.abs(teacher.act(x)).max() > 1e-3  # not a map that gives zero for everything


def test_the_planner_plans_over_sonic_with_its_histories_in_every_trial(sonic_dir):
    """A real evaluation loop with SONIC's view and the planner: each planning step's trials start from the real
    environment's decoder histories (this step's included) and push their own steps after them (mutation tried:
    the trials' views not loaded, so each starts a fresh history)."""
    from softtrack.env.reference import EnvTask
    from softtrack.eval.rollout import TrackingRunner
    from softtrack.motion.library import window_set
    from softtrack.planner.config import PlannerConfig
    from softtrack.planner.sampling import PlannerPolicy
    from softtrack.policy.sonic import load_sonic
    from softtrack.soil.config import SoilConfig
    from softtrack.soil.setup import build_world
    from softtrack.terrain.map import build_map
    from softtrack.terrain.placement import PlacementConfig, Placer

    teacher = load_sonic(f"sonic:{sonic_dir}")
    cfg = PlannerConfig(samples=3, horizon=4, interval=2)
    placer = Placer(build_map(0), PlacementConfig(), seed=23)
    host, coupling = build_world(SoilConfig(backend="surrogate"), ["sand"], placer, drive=teacher.drive)
    policy = PlannerPolicy(teacher, cfg, seed=23)
    runner = TrackingRunner([EnvTask("sand", window_set("dev")[0])], policy, seed=23, host=host, placer=placer,
                            coupling=coupling, teacher_view=teacher.observer(1))
    for _ in range(5):  # plans at steps 1, 3 and 5
        runner.step()
        if policy.since == 1:  # this step planned: the trials pushed horizon - 1 steps after the real history
            real, trial = runner.teacher_view.history.buf, policy.world.view.history.buf
            lag = cfg.horizon - 1
            for k in real:
                for c in range(cfg.samples):
                    np.testing.assert_array_equal(trial[k][c, :-lag], real[k][0, lag:], err_msg=k)
                assert not np.array_equal(trial[k][0, -1], real[k][0, -1]), k  # the trial's own last step
    assert policy.plans == 3


def write_sonic_motion(d, clip):
    """A clip written as GEAR-SONIC's deployment reference reads motions (written here from that description):
    CSVs with a header line, joints in IsaacLab order, bodies pelvis then torso_link (IsaacLab body 0 and 9)."""
    d.mkdir(parents=True, exist_ok=True)
    bodies = [clip.body_index("pelvis"), clip.body_index("torso_link")]

    def csv(name, a, head):
        np.savetxt(d / name, a, delimiter=",", header=",".join(f"{head}_{i}" for i in range(a.shape[1])),
                   comments="", fmt="%.9f")

    csv("joint_pos.csv", clip.joint_pos[:, IL], "joint")
    csv("joint_vel.csv", clip.joint_vel[:, IL], "joint_vel")
    csv("body_pos.csv", clip.body_pos_w[:, bodies].reshape(len(clip.joint_pos), -1), "body_pos")
    csv("body_quat.csv", clip.body_quat_w[:, bodies].reshape(len(clip.joint_pos), -1), "body_quat")
    (d / "metadata.txt").write_text(f"Body part indexes:\n[0 9]\nTotal timesteps: {len(clip.joint_pos)}\n")
    return d


def test_a_sonic_motion_folder_loads_as_the_clip_it_was_written_from(tmp_path, capsys):
    """The dev clip written in SONIC's motion format and read back through --clips: joints back in our order,
    every body's pose from forward kinematics equal to the clip's own (which came from the same kinematics), and
    it evaluates with the holosoma teacher (mutations tried: the IsaacLab columns read in our order; the torso
    read as the pelvis)."""
    from softtrack.cli import main
    from softtrack.motion.library import resolve_clips

    (clip,) = resolve_clips(("dev:dev0_5s",))
    root = tmp_path / "motions"
    write_sonic_motion(root / "dev0_sonic", clip)
    (back,) = resolve_clips((str(root),))
    assert back.name == "dev0_sonic" and back.fps == 50.0 and back.num_frames == clip.num_frames
    np.testing.assert_allclose(back.joint_pos, clip.joint_pos, atol=1e-8)
    for b in ("pelvis", "torso_link", "left_ankle_roll_link", "right_wrist_yaw_link"):
        np.testing.assert_allclose(back.body_pos_w[:, back.body_index(b)], clip.body_pos_w[:, clip.body_index(b)],
                                   atol=1e-6, err_msg=b)
        np.testing.assert_allclose(np.abs(np.sum(back.body_quat_w[:, back.body_index(b)] *
                                                 clip.body_quat_w[:, clip.body_index(b)], -1)), 1.0, atol=1e-6)
    (tmp_path / "bad").mkdir()
    with pytest.raises(Exception, match="neither a GEAR-SONIC motion"):
        resolve_clips((str(tmp_path / "bad"),))
    # softtrack clips lists what is on disk, each motion validated
    assert main(["clips", "--teacher", "holosoma-ppo", "--paths", str(root)]) == 0
    assert f"dev0_sonic (sonic): {clip.duration:.2f} s at 50 fps" in capsys.readouterr().out
    out = tmp_path / "ev"
    code = main(["evaluate", "--clips", str(root / "dev0_sonic"), "--families", "ground", "--duration", "0.5",
                 "--out", str(out)])
    assert code == 0, capsys.readouterr().err[-2000:]
    ev = json.loads((out / "evaluation.json").read_text())
    assert ev["families"]["ground"]["robot_seconds"] > 0


def test_a_split_over_a_set_of_motions(tmp_path, capsys):
    """Three motions on disk split by the windows' rule (dev the fastest, reserved the next, train the rest), each
    set loaded back with --clips FILE:SET; a motion changed after the split is refused."""
    from softtrack.cli import main
    from softtrack.motion.library import mean_planar_speed, resolve_clips

    clips = resolve_clips(("dev",))
    speed = {c.name: mean_planar_speed(c, 0.0, c.duration - 1.0 / c.fps) for c in clips}
    for c in clips:
        write_sonic_motion(tmp_path / "set" / c.name, c)
    split = tmp_path / "split.json"
    assert main(["clips", "--teacher", "holosoma-ppo", "--paths", str(tmp_path / "set"), "--write-split",
                 str(split)]) == 0
    capsys.readouterr()
    order = sorted(speed, key=lambda n: -speed[n])
    for set_name, want in (("dev", order[:1]), ("reserved", order[1:2]), ("train", order[2:])):
        assert [c.name for c in resolve_clips((f"{split}:{set_name}",))] == want, set_name
    (tmp_path / "set" / order[0] / "joint_pos.csv").write_text("changed\n" + "0," * 28 + "0\n")
    with pytest.raises(Exception, match="changed since the split"):
        resolve_clips((f"{split}:dev",))


def test_a_retargeters_qpos_becomes_the_clip_it_samples():
    """The dev clip's pelvis and joints sampled at 25 fps as a (T, 36) qpos, as holosoma-retargeting writes it,
    come back at 50 fps through motion.retarget: the joints are the linear interpolation of the samples
    (computed here with np.interp), the pelvis orientation the samples' slerp, the bodies near the original's
    (mutations tried: the quaternion read as xyzw; the joints not resampled)."""
    from softtrack.motion.library import resolve_clips
    from softtrack.motion.retarget import clip_from_qpos

    (clip,) = resolve_clips(("dev:dev0_5s",))
    src = np.arange(0, clip.num_frames, 2)  # 25 fps
    qpos = np.concatenate([clip.root_pos[src], clip.root_quat[src], clip.joint_pos[src]], axis=1)
    back = clip_from_qpos("dev0_rt", qpos, 25.0, {"test": True})
    t = np.arange(back.num_frames) / 50.0
    assert back.fps == 50.0 and back.num_frames == src[-1] + 1
    want = np.stack([np.interp(t, src / 50.0, clip.joint_pos[src, j]) for j in range(29)], axis=1)
    np.testing.assert_allclose(back.joint_pos, want, atol=1e-9)
    np.testing.assert_allclose(back.joint_vel[1:-1], (want[2:] - want[:-2]) / 0.04, atol=1e-6)
    odd = np.arange(1, back.num_frames - 1, 2)  # between two samples: the slerp's midpoint
    mid = Rotation.from_quat(clip.root_quat[src], scalar_first=True)
    for k in odd[:20]:
        a, b = mid[k // 2], mid[k // 2 + 1]
        half = a * Rotation.from_rotvec((a.inv() * b).as_rotvec() / 2)
        assert (half.inv() * Rotation.from_quat(back.root_quat[k], scalar_first=True)).magnitude() < 1e-6
    n = back.num_frames
    for body in ("left_ankle_roll_link", "torso_link"):
        np.testing.assert_allclose(back.body_pos_w[:, back.body_index(body)],
                                   clip.body_pos_w[:n, clip.body_index(body)], atol=0.03, err_msg=body)


def test_train_distill_and_the_mpc_run_over_sonic(sonic_dir, tmp_path, capsys):
    """Every command but export runs over the written files at the smallest size: PPO of the residual over SONIC's
    PyTorch mirror (its rollout buffer holds SONIC's input), the checkpoint evaluated over the same files (and
    refused over the holosoma teacher), distillation's planner labels and readout, and the MPC."""
    from softtrack.cli import main

    teacher = f"sonic:{sonic_dir}"
    assert main(["train", "--teacher", teacher, "--soil", "rigid", "--rollouts", "1", "--envs", "2",
                 "--env.families", "ground", "--env.clips", "dev", "--out", str(tmp_path / "t")]) == 0
    ck = tmp_path / "t" / "checkpoints" / "final.pt"
    cfg = json.loads((tmp_path / "t" / "config.json").read_text())
    assert cfg["teacher_identity"]["teacher_layout"] == "release" and cfg["teacher_identity"]["teacher_files"]
    assert main(["evaluate", "--teacher", teacher, "--policy", str(ck), "--families", "ground", "--duration", "0.3",
                 "--out", str(tmp_path / "r")]) == 0
    assert main(["evaluate", "--policy", str(ck), "--families", "ground", "--duration", "0.3",
                 "--out", str(tmp_path / "r2")]) == 2
    assert "was trained over teacher" in capsys.readouterr().err
    assert main(["distill", "--teacher", teacher, "--out", str(tmp_path / "d"), "--families", "mud", "--clips",
                 "train:train00@1.5", "train:train08@1.5", "--seconds", "0.3", "--rounds", "1", "--planner.samples",
                 "3", "--planner.horizon", "4", "--epochs", "2", "--readout-seeds", "24", "--eval-duration", "0.3",
                 "--eval-families", "mud"]) == 0
    assert json.loads((tmp_path / "d" / "comparison.json").read_text())["readout"]["seeds"] == [24]
    assert main(["evaluate", "--teacher", teacher, "--policy", "mpc", "--families", "sand", "--duration", "0.3",
                 "--planner.samples", "3", "--planner.horizon", "4", "--soil", "surrogate",
                 "--out", str(tmp_path / "m")]) == 0
    ev = json.loads((tmp_path / "m" / "evaluation.json").read_text())
    assert ev["policy"]["teacher_convention"] == "sonic" and ev["policy"]["policy"] == "mpc"


@pytest.mark.slow
def test_make_retarget_writes_a_clip_that_is_listed_and_evaluates(tmp_path, capsys):
    """holosoma-retargeting's own retargeter (its venv, `make test-slow` builds .venv-retarget and names its python
    in SOFTTRACK_RETARGET_VENV) on its OMOMO demo motion, through scripts/retarget_holosoma.py: the clip it writes is
    listed by `softtrack clips --paths` and evaluated by the holosoma teacher through `--clips PATH` on ground (the
    teacher may fail on it; the data path must not). About 3 minutes on one core. Mutation tried: the script
    passing the retargeter's rate halved to clip_from_qpos fails it (the clip lasts twice the motion)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from softtrack import cli

    venv = os.environ.get("SOFTTRACK_RETARGET_VENV")
    if not venv:
        pytest.skip("needs holosoma-retargeting's venv: run `make test-slow` (it builds .venv-retarget)")
    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "retarget"
    r = subprocess.run([sys.executable, str(root / "scripts" / "retarget_holosoma.py"), "--out", str(out),
                        "--venv", venv], capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stderr[-3000:]
    clip = out / "sub3_largebox_003.npz"
    prov = json.loads((out / "sub3_largebox_003.json").read_text())
    raw = prov["retargeter"]
    assert prov["clip"]["fps"] == 50 and prov["clip"]["duration_s"] > 6.0
    # the clip lasts what the retargeter's motion lasts (its frames at its own rate)
    assert abs(prov["clip"]["duration_s"] - (raw["frames"] - 1) / raw["fps"]) <= 0.02, prov
    capsys.readouterr()
    assert cli.main(["clips", "--paths", str(out)]) == 0
    assert "sub3_largebox_003" in capsys.readouterr().out
    ev = tmp_path / "ev"
    assert cli.main(["evaluate", "--clips", str(clip), "--families", "ground", "--duration", "2", "--out", str(ev)]) == 0
    fam = json.loads((ev / "evaluation.json").read_text())["families"]["ground"]
    assert fam["control_steps"] > 0 and np.isfinite(fam["root_rmse_m"])
