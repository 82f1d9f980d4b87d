"""`softtrack export`: a residual policy (teacher + bounded residual + its history) as one ONNX graph.

The graph computes, for a batch of robots (batch dimension free, 1 on a robot), exactly what
``eval.policies.ResidualPolicy`` computes at one control step:

  inputs   obs                  (B, 154) the teacher's own observation, holosoma layout (``obs_layout`` in
                                          the metadata; softtrack.teacher.OBS_SLICES), the same values
                                          the teacher file takes
           projected_gravity    (B, 3)   unit gravity (0, 0, -1) in the pelvis frame (IMU)
           base_quat_w          (B, 4)   pelvis orientation in the world, wxyz (its yaw is the heading)
           base_lin_vel_w       (B, 3)   pelvis linear velocity in the world, m/s
           anchor_pos_error_w   (B, 3)   reference pelvis position minus robot pelvis position, world, m
           ref_anchor_lin_vel_w (B, 3)   reference pelvis linear velocity, world, m/s
           history              (B, 930) the residual's proprioceptive history, the previous call's
                                          ``history_out`` (zeros at the first call: ``reset`` fills it)
           reset                (B, 1)   1.0 at an episode's first step (the history is filled with this
                                          step's sample), else 0.0
  outputs  actions              (B, 29)  normalized actions, the teacher's convention (feed back as the
                                          next ``obs[:, 0:29]`` after the +-100 clip)
           joint_pos_target     (B, 29)  rad: default_dof_angles + action_scale * clip(actions, +-20),
                                          the PD targets (kp, kd in the metadata)
           history_out          (B, 930) the state to pass as ``history`` at the next step

The history is explicit state: the graph holds none. Its layout: five terms, term-major, oldest
sample first within a term (gravity 3, base_ang_vel 3, joint_pos 29, joint_vel 29, prev_action 29,
ten samples each; env/observations.py), values unclipped (the graph clips them to +-10 where the
residual reads them).

The teacher inside is the PyTorch mirror of the teacher file's ``obs -> actions`` path
(teacher.torch_teacher_from_onnx), so the export needs no second copy of its weights beside it.
The metadata copies the teacher file's (holosoma convention: dof_names, kp, kd, ...) and adds
action_scale, default_dof_angles, obs_layout and the input/output description; a JSON sidecar
(OUT.json) records provenance: checkpoint and teacher SHA256, the softtrack revision, versions.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
import tyro

from softtrack.env import observations as O
from softtrack.errors import InputError
from softtrack.robot import COMMAND_CLIP, JOINT_NAMES
from softtrack.teacher import DEFAULT_TEACHER, OBS_CLIP, OBS_SIZE, OBS_SLICES

DEPLOY_FORMAT = "softtrack-deploy-v1"
OPSET = 17
INPUTS = (("obs", OBS_SIZE), ("projected_gravity", 3), ("base_quat_w", 4), ("base_lin_vel_w", 3),
          ("anchor_pos_error_w", 3), ("ref_anchor_lin_vel_w", 3), ("history", O.HISTORY_SIZE), ("reset", 1))
OUTPUTS = (("actions", 29), ("joint_pos_target", 29), ("history_out", O.HISTORY_SIZE))
STATE = {"history": "history_out"}
"""Each state input and the output that feeds it at the next step."""
INPUT_DOC = {
    "obs": "the teacher's observation (obs_layout), holosoma WBT convention; obs[:, 0:29] is the previous actions",
    "projected_gravity": "unit gravity (0, 0, -1) in the pelvis frame",
    "base_quat_w": "pelvis orientation in the world frame, wxyz (only its yaw is used: the heading frame)",
    "base_lin_vel_w": "pelvis linear velocity, world frame, m/s",
    "anchor_pos_error_w": "reference pelvis position minus robot pelvis position, world frame, m",
    "ref_anchor_lin_vel_w": "reference pelvis linear velocity, world frame, m/s",
    "history": "the previous step's history_out (state; zeros with reset = 1 at an episode's first step); its "
               "joint positions are relative to default_dof_angles (as obs's dof_pos), the graph clips the "
               "whole history to +-10 where the residual reads it",
    "reset": "1.0 at an episode's first step (fills the history with this step's sample), else 0.0",
}
OUTPUT_DOC = {
    "actions": "normalized actions (teacher convention), the teacher's mean plus the residual's correction: "
               "target = default_dof_angles + action_scale * clip(actions, +-command_clip)",
    "joint_pos_target": "PD position targets, rad, joint order dof_names",
    "history_out": "state: pass as `history` at the next step",
}


class ExportInputError(InputError):
    pass


@dataclass(frozen=True)
class ExportConfig:
    """Write a residual policy (its frozen teacher, the bounded residual and its history) as one ONNX graph
    that takes the robot-side observation and returns joint targets, plus OUT.json with its provenance."""
    policy: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="POLICY")]
    """A policy shipped in the package (data/policies, e.g. soil-residual-v1) or a checkpoint file from
    `softtrack train` (final.pt)."""
    out: Annotated[Path, tyro.conf.arg(aliases=("-o",))] = Path("policy.onnx")
    """The ONNX file to write; its provenance goes beside it as OUT.json (e.g. policy.onnx.json)."""
    teacher: str = DEFAULT_TEACHER
    """The frozen teacher the checkpoint was trained over: a registered name or an ONNX file in the holosoma or
    mjlab convention (a checkpoint over another teacher file is refused)."""
    check_batch: int = 64
    """Random observations on which the written file (onnxruntime) is compared with the PyTorch policy; the
    largest difference goes into OUT.json."""


class DeployGraph:
    """Builds the torch.nn.Module that is exported (kept in a factory: torch is imported lazily)."""

    @staticmethod
    def module(actor, offset: np.ndarray, default_pos: np.ndarray, action_scale: np.ndarray):
        import torch

        terms = O.HISTORY_TERMS
        L = O.HISTORY_LENGTH
        sl = OBS_SLICES

        class Deploy(torch.nn.Module):
            def __init__(self):
                super().__init__()
                self.actor = actor
                self.register_buffer("offset", torch.as_tensor(offset, dtype=torch.float32))
                self.register_buffer("default_pos", torch.as_tensor(default_pos, dtype=torch.float32))
                self.register_buffer("action_scale", torch.as_tensor(action_scale, dtype=torch.float32))

            def forward(self, obs, projected_gravity, base_quat_w, base_lin_vel_w, anchor_pos_error_w,
                        ref_anchor_lin_vel_w, history, reset):
                pc = O.PROPRIO_CLIP
                sample = {"gravity": projected_gravity, "base_ang_vel": obs[:, sl["base_ang_vel"]],
                          "joint_pos": obs[:, sl["dof_pos"]], "joint_vel": obs[:, sl["dof_vel"]],
                          "prev_action": torch.clamp(obs[:, sl["actions"]], -pc, pc)}
                fresh = reset > 0.5  # (B, 1)
                blocks, k = [], 0
                for name, d in terms:
                    old = history[:, k:k + L * d]
                    x = sample[name]
                    shifted = torch.cat([old[:, d:], x], dim=1)
                    filled = x.repeat(1, L)
                    blocks.append(torch.where(fresh, filled, shifted))
                    k += L * d
                history_out = torch.cat(blocks, dim=1)
                mean = self.actor.teacher(obs) + self.offset
                # the heading frame: yaw of the pelvis, as cos/sin of atan2(a, b) without atan2
                w, x, y, z = base_quat_w[:, 0:1], base_quat_w[:, 1:2], base_quat_w[:, 2:3], base_quat_w[:, 3:4]
                a = 2 * (w * z + x * y)
                b = 1 - 2 * (y * y + z * z)
                r = torch.sqrt(a * a + b * b)
                c, s = b / r, a / r

                def heading(v):
                    return c * v[:, 0:1] + s * v[:, 1:2], -s * v[:, 0:1] + c * v[:, 1:2]

                ex, ey = heading(anchor_pos_error_w)
                rvx, rvy = heading(ref_anchor_lin_vel_w)
                vx, vy = heading(base_lin_vel_w)
                vc = O.FEEDBACK_VEL_CLIP
                xy, zc = O.FEEDBACK_XY_CLIP_M, O.FEEDBACK_Z_CLIP_M
                feedback = torch.cat([
                    torch.clamp(ex, -xy, xy), torch.clamp(ey, -xy, xy),
                    torch.clamp(rvx, -vc, vc) / vc, torch.clamp(rvy, -vc, vc) / vc,
                    torch.clamp(vx, -vc, vc) / vc, torch.clamp(vy, -vc, vc) / vc,
                    torch.clamp(anchor_pos_error_w[:, 2:3], -zc, zc) / zc,
                    torch.clamp(base_lin_vel_w[:, 2:3], -vc, vc) / vc,
                ], dim=1)
                feats = torch.cat([torch.clamp(history_out, -pc, pc), torch.clamp(mean, -pc, pc), feedback], dim=1)
                actions = mean + self.actor.correction(feats)
                target = self.default_pos + self.action_scale * torch.clamp(actions, -COMMAND_CLIP, COMMAND_CLIP)
                return actions, target, history_out

        m = Deploy()
        m.eval()
        return m


def resolve_policy(spec: str) -> tuple[Path, str | None]:
    """(checkpoint path, shipped name or None) of a POLICY argument."""
    from softtrack.policy.checkpoint import shipped_policies, shipped_policy_path

    if spec in shipped_policies():
        return shipped_policy_path(spec), spec
    path = Path(spec)
    if not path.is_file():
        raise ExportInputError(f"POLICY {spec!r} is neither a shipped policy ({', '.join(shipped_policies())}) "
                               "nor a checkpoint file")
    return path, None


def robot_side() -> dict:
    """What softtrack's host sets that the G1 MJCF does not, so that a robot-side loop (examples/
    deploy_onnx_mujoco.py) builds the very scene the policy was evaluated in (host/scene.py)."""
    from softtrack import assets
    from softtrack.host.scene import DECIMATION, PHYSICS_DT, RIGID_FRICTION, SceneConfig

    sc = SceneConfig()
    return {
        "mjcf": {"package": assets.G1_MJCF[0], "path": assets.G1_MJCF[1], "sha256": assets.asset_sha256(assets.G1_MJCF)},
        "physics_dt": PHYSICS_DT, "decimation": DECIMATION, "integrator": sc.integrator,
        "joint_frictionloss": sc.joint_frictionloss,
        "joint_frictionloss_note": "the MJCF sets 0.1 on every joint; the teacher trained with 0, and the host sets 0",
        "armature": "as in the MJCF (not changed)",
        "floor": {"name": "floor", "type": "plane", "z": 0.0, "size": [0.0, 0.0, 0.05], "friction": list(RIGID_FRICTION),
                  "note": "the MJCF names a `floor` geom in its foot contact pairs: add it before compiling"},
        "drives": "each motor becomes a PD position drive evaluated inside every physics tick: gainprm[0] = kp, "
                  "biasprm[1:3] = (-kp, -kd), ctrl = joint_pos_target, ctrl unlimited, force limited to "
                  "+-effort_limit (the MJCF's ctrlrange, +-88 on the hip roll motors, is not the limit: 139)",
        "contact": "the MJCF's own contact settings and pairs (solref, solimp, condim), unchanged",
        "tick": "mj_step2 then mj_step1 (after mj_forward at a reset), so that the body orientations read for the "
                "next observation (motion_ref_ori_b uses the torso's) describe the state after the tick; a plain "
                "mj_step leaves them one tick old, which moved the tracked pelvis by centimetres in our tests",
        "reference_timing": "at control step k the observation's motion_command and motion_ref_ori_b and the "
                            "anchor inputs use the reference's frame k (50 fps, one frame per control step); "
                            "an episode starts at frame 0 in the reference state (root pose and velocities, "
                            "joint angles and velocities of frame 0)",
    }


def terminations() -> dict:
    """The evaluation's failure rule (env/terminations.py), for a robot-side loop to count failures alike."""
    from dataclasses import asdict

    from softtrack.env.terminations import TerminationConfig

    return {**asdict(TerminationConfig()),
            "rule": "failure if |pelvis z - reference pelvis z| > anchor_height_threshold_m for anchor_height_sustain_s "
                    "(counted after anchor_height_grace_s of episode age) or > anchor_height_immediate_m at once, or "
                    "the full pelvis orientation error > anchor_ori_threshold_rad"}


def metadata(teacher, drive) -> dict[str, str]:
    """The file's metadata: the teacher file's own (holosoma convention, its values kept as they are), then
    ours on top, each value JSON text."""
    md = {k: v if isinstance(v, str) else json.dumps(v) for k, v in
          teacher.session.session.get_modelmeta().custom_metadata_map.items()}
    ours = {
        "softtrack_format": DEPLOY_FORMAT,
        "dof_names": list(JOINT_NAMES),
        "kp": [float(v) for v in drive["kp"]], "kd": [float(v) for v in drive["kd"]],
        "action_scale": [float(v) for v in drive["action_scale"]],
        "default_dof_angles": [float(v) for v in drive["default_pos"]],
        "effort_limit": [float(v) for v in drive["effort_limit"]],
        "command_clip": COMMAND_CLIP, "obs_clip": OBS_CLIP,
        "command_clip_applies_to": "the actions: the graph computes joint_pos_target = default_dof_angles + "
                                   "action_scale * clip(actions, +-command_clip); the motion command is not clipped",
        "obs_clip_applies_to": "the previous actions fed back as obs[:, 0:29], clipped to +-obs_clip by the caller",
        "anchor_body": "pelvis: the anchor_* and base_* inputs are the pelvis (the teacher's motion_ref_ori_b is "
                       "about the torso_link; the embedded holosoma config's anchor name is its own, not these inputs')",
        "obs_layout": {k: [s.start, s.stop] for k, s in OBS_SLICES.items()},
        "history_layout": {"terms": [[n, d] for n, d in O.HISTORY_TERMS], "length": O.HISTORY_LENGTH,
                           "order": "term-major, oldest sample first within a term; stored unclipped, clipped to "
                                    "+-10 inside the graph; joint_pos relative to default_dof_angles"},
        "inputs": INPUT_DOC, "outputs": OUTPUT_DOC, "state": STATE,
        "control_dt": 0.02,
        "robot_side": robot_side(),
        "terminations": terminations(),
    }
    md.update({k: json.dumps(v) for k, v in ours.items()})  # every value JSON (holosoma-inference json.loads each)
    return md


def export_policy(spec: str, out: Path, teacher_spec: str | None = None, check_batch: int = 64) -> dict:
    """Write OUT (the graph) and OUT.json (provenance); returns the sidecar's record."""
    import onnx
    import onnxruntime as ort
    import torch

    from softtrack.hashing import sha256_file
    from softtrack.policy.checkpoint import build_actor, load_checkpoint
    from softtrack.policy.teachers import load_teacher
    from softtrack.provenance import atomic_write_bytes, git_revision, versions, write_json
    from softtrack.robot import G1Spec
    from softtrack.teacher import TeacherIntegrityError

    path, shipped = resolve_policy(spec)
    ck = load_checkpoint(path)
    teacher = load_teacher(teacher_spec)
    if ck["teacher_sha256"] != teacher.sha256:
        raise TeacherIntegrityError(f"{path} was trained over teacher {ck['teacher_sha256'][:12]}, not --teacher "
                                    f"{teacher.name} ({teacher.sha256[:12]}); give --teacher")
    offset_value = float(ck.get("teacher_ankle_offset", 0.0))
    actor = build_actor(teacher.torch_module(), offset_value)
    actor.load_residual(ck["residual"])
    actor.eval()
    spec_g1 = G1Spec(drive=teacher.drive) if teacher.drive is not None else G1Spec()
    drive = {"kp": spec_g1.kp, "kd": spec_g1.kd, "action_scale": spec_g1.action_scale, "default_pos": spec_g1.default_pos,
             "effort_limit": spec_g1.effort_limit}
    # the handicap lives inside actor.teacher (HandicappedTeacher): no second offset in the graph
    module = DeployGraph.module(actor, np.zeros(29, np.float32), spec_g1.default_pos, spec_g1.action_scale)
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    example = example_inputs(rng, 2)
    import io
    import warnings

    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the legacy exporter's deprecation notice
        torch.onnx.export(module, tuple(torch.from_numpy(v) for v in example.values()), buf, dynamo=False,
                          input_names=[n for n, _ in INPUTS], output_names=[n for n, _ in OUTPUTS],
                          dynamic_axes={n: {0: "batch"} for n, _ in (*INPUTS, *OUTPUTS)}, opset_version=OPSET)
    model = onnx.load_from_string(buf.getvalue())
    model.producer_name = "softtrack"
    for k, v in metadata(teacher, drive).items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.checker.check_model(model)
    out = Path(out)
    atomic_write_bytes(out, model.SerializeToString())
    # the written file against the PyTorch policy it came from
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    feeds = example_inputs(rng, check_batch)
    got = sess.run(None, feeds)
    with torch.no_grad():
        want = [t.numpy() for t in module(*(torch.from_numpy(v) for v in feeds.values()))]
    check = max(float(np.max(np.abs(g - w))) for g, w in zip(got, want))
    record = {
        "format": DEPLOY_FORMAT, "file": out.name, "onnx_sha256": sha256_file(out),
        "policy": spec, "shipped_policy": shipped, "checkpoint": str(path), "checkpoint_sha256": sha256_file(path),
        "checkpoint_rollout": ck["rollout"], "teacher_ankle_offset": offset_value,
        **teacher.info(), "softtrack_git": git_revision(), "versions": versions(), "opset": OPSET,
        "inputs": {n: {"shape": ["batch", d], "doc": INPUT_DOC[n]} for n, d in INPUTS},
        "outputs": {n: {"shape": ["batch", d], "doc": OUTPUT_DOC[n]} for n, d in OUTPUTS},
        "state": STATE,
        "export_check": {"random_inputs": check_batch, "max_abs_diff_vs_torch": check},
    }
    write_json(Path(str(out) + ".json"), record)
    return record


def example_inputs(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    """Plausible random inputs of every kind (a unit quaternion, zeros/ones for reset)."""
    feeds = {name: rng.normal(0.0, 0.5, (n, d)).astype(np.float32) for name, d in INPUTS}
    q = rng.normal(size=(n, 4))
    feeds["base_quat_w"] = (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32)
    feeds["reset"] = (rng.uniform(size=(n, 1)) < 0.5).astype(np.float32)
    return feeds


def run_export(cfg: ExportConfig) -> dict:
    if cfg.check_batch < 1:
        raise ExportInputError("--check-batch must be at least 1")
    return export_policy(cfg.policy, cfg.out, cfg.teacher, cfg.check_batch)
