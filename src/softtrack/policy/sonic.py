"""The GEAR-SONIC teacher behind an adapter: ``--teacher sonic:DIR`` (docs/teachers.md).

GEAR-SONIC (NVIDIA, github.com/NVlabs/GR00T-WholeBodyControl) is the generalist G1 motion tracker the report
*Motion tracking on sand and mud* freezes. Its weights are published on a model hub under the NVIDIA Open
Model License, not in a package, so softtrack never downloads them: a user who holds them points ``--teacher
sonic:DIR`` at a folder with the deployment's three files, ``model_encoder.onnx``, ``model_decoder.onnx`` and
``observation_config.yaml`` (the files of one layout: the release, low-latency or v1.1 folder). Written from
the repository's deployment reference (gear_sonic_deploy/src/g1/g1_deploy_onnx_ref, cited per constant below
as DEP/...), in our own code.

The two networks, every control tick (50 Hz), batch 1 each:

- **encoder** ``obs_dict`` (1, N) -> ``encoded_tokens`` (1, 64): the reference motion's future in the G1
  mode (mode id 0): the terms of the configuration's ``encoder_observations`` concatenated in its order, each
  with the width its name gives; only the G1 mode's required terms are filled, every other slot is zero
  (DEP/src/g1_deploy_onnx_ref.cpp, the observation gatherer):
  ``encoder_mode_4`` = (mode id, 0, 0, 0); ``motion_joint_positions_{F}frame_step{S}`` and
  ``motion_joint_velocities_...``: the reference's absolute joint angles (rad) / velocities (rad/s) at frames
  now, now + S, ..., now + (F - 1) S ticks (clamped at the clip's last frame), frame-major, joints in
  IsaacLab order; ``motion_anchor_orientation[_heading]_{F}frame_step{S}``: per frame the first two columns,
  row by row, of the rotation conj(robot pelvis) * reference pelvis (``_heading``: the robot's yaw only).
- **decoder** ``obs_dict`` (1, 994) -> ``action`` (1, 29): the token, then 10-tick histories (oldest first,
  newest = this tick) of the pelvis angular velocity (body frame), the joint angles minus the defaults, the
  joint velocities, the previous actions (raw network outputs) and the gravity direction in the pelvis frame,
  joints in IsaacLab order, nothing scaled or clipped.
- **action** (IsaacLab order) -> PD target per joint m (MuJoCo order, = ours):
  default[m] + action[isaaclab index of m] * scale[m]; stiffness, damping and scale from the motor armatures
  (kp = armature w^2, kd = 2 zeta armature w, w = 2 pi 10 Hz, zeta = 2; scale = 0.25 effort / kp of the motor;
  DEP/include/policy_parameters.hpp). SONIC's G1 has the 7520-22 motor at the hip pitch (the file: "old is
  7520_14 new is 7520_22"), where the report's table has the 7520-14, so its drive is its own (a
  ``robot.Drive``, recorded in every run).

What differs from the deployment reference, and why: a new episode's histories are filled with its first
tick's values (as training's history buffer does on reset) where the C++ pads with zeros; the robot starts on
the reference's heading, so the deployment's yaw alignment is the identity and is not applied; our host clips
the normalized command at +-20 (section 5.1) where SONIC clips nothing (not reached by a tracking policy).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from softtrack.errors import InputError
from softtrack.hashing import sha256_file
from softtrack.robot import ISAACLAB_OF_MUJOCO, JOINT_NAMES, MUJOCO_OF_ISAACLAB
from softtrack.robot import Drive as RobotDrive
from softtrack.rotations import yaw_of
from softtrack.teacher import motion_ref_ori_b

PREFIX = "sonic:"
FILES = ("model_encoder.onnx", "model_decoder.onnx", "observation_config.yaml")
TOKEN_SIZE = 64
DECODER_SIZE = 994
G1_MODE = "g1"

ISAACLAB_JOINT_NAMES = tuple(JOINT_NAMES[m] for m in MUJOCO_OF_ISAACLAB)
"""SONIC's (IsaacLab's) joint order; ours (robot.JOINT_NAMES) is the MuJoCo order of the same file."""

# DEP/include/policy_parameters.hpp: motor armatures (kg m^2), effort limits (N m), gain rule
ARMATURE = {"5020": 0.003609725, "7520_14": 0.010177520, "7520_22": 0.025101925, "4010": 0.00425}
EFFORT = {"5020": 25.0, "7520_14": 88.0, "7520_22": 139.0, "4010": 5.0}
NATURAL_FREQ = 10 * 2.0 * 3.1415926535  # the file's own pi
DAMPING_RATIO = 2.0
MOTORS = {"hip_pitch": ("7520_22", 1), "hip_roll": ("7520_22", 1), "hip_yaw": ("7520_14", 1),
          "knee": ("7520_22", 1), "ankle_pitch": ("5020", 2), "ankle_roll": ("5020", 2), "waist_yaw": ("7520_14", 1),
          "waist_roll": ("5020", 2), "waist_pitch": ("5020", 2), "shoulder_pitch": ("5020", 1),
          "shoulder_roll": ("5020", 1), "shoulder_yaw": ("5020", 1), "elbow": ("5020", 1), "wrist_roll": ("5020", 1),
          "wrist_pitch": ("4010", 1), "wrist_yaw": ("4010", 1)}
"""Joint kind -> (motor, gain multiple): the kps/kds arrays' rows (ankles and waist roll/pitch at twice the
5020's gains; their action scale stays the 5020's)."""
DEFAULT_ANGLES = {"left_hip_pitch_joint": -0.312, "left_knee_joint": 0.669, "left_ankle_pitch_joint": -0.363,
                  "right_hip_pitch_joint": -0.312, "right_knee_joint": 0.669, "right_ankle_pitch_joint": -0.363,
                  "left_shoulder_pitch_joint": 0.2, "left_shoulder_roll_joint": 0.2, "left_elbow_joint": 0.6,
                  "right_shoulder_pitch_joint": 0.2, "right_shoulder_roll_joint": -0.2, "right_elbow_joint": 0.6}
"""DEP/include/policy_parameters.hpp default_angles (every other joint 0)."""

LAYOUTS = {1762: "release", 1247: "low_latency", 1751: "sonic_v1_1"}
"""Encoder input width -> the published layout it is (docs/teachers.md); the configuration decides the terms."""


SONIC_HINT = ("the weights are NVIDIA's, under the NVIDIA Open Model License, on the Hugging Face hub as "
              "nvidia/GEAR-SONIC; download a layout's folder there yourself: docs/teachers.md")


class SonicInputError(InputError):
    """A sonic:DIR that lacks a file, or whose files do not fit SONIC's deployment contract."""


def joint_kind(name: str) -> str:
    return re.sub(r"^(left|right)_|_joint$", "", name)


def sonic_drive() -> RobotDrive:
    """SONIC's PD drive in our joint order (see the module docstring)."""
    kp, kd, scale = [], [], []
    for n in JOINT_NAMES:
        motor, mult = MOTORS[joint_kind(n)]
        k = ARMATURE[motor] * NATURAL_FREQ ** 2
        kp.append(mult * k)
        kd.append(mult * 2.0 * DAMPING_RATIO * ARMATURE[motor] * NATURAL_FREQ)
        scale.append(0.25 * EFFORT[motor] / k)
    default = [DEFAULT_ANGLES.get(n, 0.0) for n in JOINT_NAMES]
    return RobotDrive(tuple(kp), tuple(kd), tuple(scale), tuple(default),
                      source="GEAR-SONIC deployment reference (policy_parameters.hpp: armature gains, "
                             "0.25 effort / kp, default_angles)")


# ---- the observation configuration --------------------------------------------------------------
_FRAMES = re.compile(r"^(?P<base>.+?)_(?P<f>\d+)frame_step(?P<s>\d+)$")
_WIDTH = {"encoder_mode_4": 4, "motion_joint_positions": 29, "motion_joint_velocities": 29,
          "motion_root_z_position": 1, "motion_anchor_orientation": 6, "motion_anchor_orientation_heading": 6,
          "motion_joint_positions_lowerbody": 12, "motion_joint_velocities_lowerbody": 12,
          "vr_3point_local_target": 9, "vr_3point_local_orn_target": 12, "smpl_joints": 72,
          "smpl_anchor_orientation": 6, "smpl_anchor_orientation_heading": 6, "motion_joint_positions_wrists": 6,
          "token_state": TOKEN_SIZE, "his_base_angular_velocity": 3, "his_body_joint_positions": 29,
          "his_body_joint_velocities": 29, "his_last_actions": 29, "his_gravity_dir": 3}
"""Per-frame width of each term the deployment reference's registry knows (its name gives frames and stride)."""
G1_TERMS = ("encoder_mode_4", "motion_joint_positions", "motion_joint_velocities", "motion_anchor_orientation",
            "motion_anchor_orientation_heading")
"""The encoder terms this adapter fills (the G1 mode's); a G1 mode that needs another is refused."""
DECODER_TERMS = ("token_state", "his_base_angular_velocity", "his_body_joint_positions", "his_body_joint_velocities",
                 "his_last_actions", "his_gravity_dir")


@dataclass(frozen=True)
class Term:
    name: str
    base: str
    frames: int
    step: int
    start: int

    @property
    def width(self) -> int:
        return _WIDTH[self.base] * self.frames

    @property
    def stop(self) -> int:
        return self.start + self.width


def parse_term(name: str, start: int, where: str) -> Term:
    m = _FRAMES.match(name)
    base, frames, step = (m["base"], int(m["f"]), int(m["s"])) if m else (name, 1, 1)
    if base not in _WIDTH:
        raise SonicInputError(f"{where}: unknown observation term {name!r}")
    return Term(name, base, frames, step, start)


def layout_terms(names: list[str], where: str) -> list[Term]:
    out, k = [], 0
    for n in names:
        t = parse_term(n, k, where)
        out.append(t)
        k = t.stop
    return out


@dataclass
class SonicConfig:
    """The parts of observation_config.yaml the adapter reads: the decoder's and encoder's enabled terms in
    order, and the G1 mode's id and required terms."""
    decoder: list[Term]
    encoder: list[Term]
    g1_mode_id: int
    g1_required: tuple[str, ...]

    @property
    def encoder_size(self) -> int:
        return self.encoder[-1].stop if self.encoder else 0

    @property
    def decoder_size(self) -> int:
        return self.decoder[-1].stop if self.decoder else 0

    @property
    def history(self) -> int:
        return max(t.frames for t in self.decoder if t.base != "token_state")


def read_config(path: Path) -> SonicConfig:
    import yaml

    where = str(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise SonicInputError(f"{where}: not a readable observation configuration ({str(e).splitlines()[0]})") from e

    def enabled(items):
        return [str(i["name"]) for i in items or [] if i.get("enabled", True)]

    if not isinstance(doc, dict) or "observations" not in doc or "encoder" not in doc:
        raise SonicInputError(f"{where}: needs `observations` and `encoder` (SONIC's observation_config.yaml)")
    enc = doc["encoder"] or {}
    modes = {str(m.get("name")): m for m in enc.get("encoder_modes") or []}
    if G1_MODE not in modes:
        raise SonicInputError(f"{where}: no encoder mode `g1` (the G1 motion-tracking mode)")
    decoder = layout_terms(enabled(doc["observations"]), where)
    encoder = layout_terms(enabled(enc.get("encoder_observations")), where)
    required = tuple(str(x) for x in modes[G1_MODE].get("required_observations") or [])
    names = {t.name for t in encoder}
    for r in required:
        if r not in names:
            raise SonicInputError(f"{where}: the g1 mode requires {r!r}, which is not an enabled encoder term")
        if parse_term(r, 0, where).base not in G1_TERMS:
            raise SonicInputError(f"{where}: the g1 mode requires {r!r}, which this adapter does not build")
    if [t.base for t in decoder] != list(DECODER_TERMS):
        raise SonicInputError(f"{where}: decoder terms {[t.name for t in decoder]} are not SONIC's "
                              f"({', '.join(DECODER_TERMS)}, in that order)")
    if len({t.frames for t in decoder if t.base != "token_state"}) != 1 or any(t.step != 1 for t in decoder):
        raise SonicInputError(f"{where}: the decoder's histories must share one length at stride 1")
    return SonicConfig(decoder, encoder, int(modes[G1_MODE].get("mode_id", 0)), required)


# ---- the observations ------------------------------------------------------------------------------
def to_isaaclab(x: np.ndarray) -> np.ndarray:
    """(..., 29) in our joint order -> IsaacLab order."""
    return x[..., list(MUJOCO_OF_ISAACLAB)]


def from_isaaclab(x: np.ndarray) -> np.ndarray:
    """(..., 29) in IsaacLab order -> our joint order."""
    return x[..., list(ISAACLAB_OF_MUJOCO)]


def yaw_quat(q: np.ndarray) -> np.ndarray:
    """The rotation about z by the heading of q (wxyz; the x axis's direction in the ground plane)."""
    yaw = yaw_of(q)
    out = np.zeros_like(q)
    out[..., 0], out[..., 3] = np.cos(yaw / 2), np.sin(yaw / 2)
    return out


def anchor_two_columns(robot_quat: np.ndarray, ref_quat: np.ndarray, heading: bool) -> np.ndarray:
    """(N, 6): first two columns, row by row, of R(conj(robot) * ref) (the holosoma teacher's motion_ref_ori_b
    term, of the pelvis here); ``heading``: the robot's yaw only."""
    return motion_ref_ori_b(yaw_quat(robot_quat) if heading else robot_quat, ref_quat)


def encoder_observation(cfg: SonicConfig, ref_joint_pos, ref_joint_vel, ref_pelvis_quat, rows, last_rows,
                        robot_pelvis_quat) -> np.ndarray:
    """(N, encoder size) float32 in the G1 mode. ``ref_*``: the reference tables (R, 29) in our joint order
    and (R, 4) wxyz; ``rows`` (N,): each environment's row now, ``last_rows`` (N,): its clip's last row;
    ``robot_pelvis_quat`` (N, 4) wxyz."""
    n = len(rows)
    out = np.zeros((n, cfg.encoder_size), np.float64)
    for t in cfg.encoder:
        if t.name not in cfg.g1_required:
            continue  # every slot the G1 mode does not use stays zero
        if t.base == "encoder_mode_4":
            out[:, t.start] = cfg.g1_mode_id
            continue
        frames = np.minimum(rows[:, None] + t.step * np.arange(t.frames)[None, :], last_rows[:, None])  # (N, F)
        if t.base in ("motion_joint_positions", "motion_joint_velocities"):
            table = ref_joint_pos if t.base == "motion_joint_positions" else ref_joint_vel
            block = to_isaaclab(table[frames])  # (N, F, 29)
        else:
            block = anchor_two_columns(np.repeat(robot_pelvis_quat[:, None], t.frames, 1), ref_pelvis_quat[frames],
                                       heading=t.base.endswith("_heading"))
        out[:, t.start:t.stop] = block.reshape(n, -1)
    return out.astype(np.float32)


@dataclass
class History:
    """The decoder's proprioceptive histories, per environment: (N, L, width) per term, oldest first."""
    n: int
    length: int
    buf: dict = field(default_factory=dict)
    fresh: np.ndarray | None = None

    SOURCES = {"his_base_angular_velocity": 3, "his_body_joint_positions": 29, "his_body_joint_velocities": 29,
               "his_last_actions": 29, "his_gravity_dir": 3}

    def __post_init__(self):
        self.buf = {k: np.zeros((self.n, self.length, d)) for k, d in self.SOURCES.items()}
        self.fresh = np.ones(self.n, bool)

    def reset(self, envs) -> None:
        self.fresh[envs] = True

    def push(self, sample: dict) -> None:
        """This tick's values (IsaacLab order for the joints); a fresh environment's history becomes its
        first tick repeated."""
        for k, v in sample.items():
            b = self.buf[k]
            b[:, :-1] = b[:, 1:]
            b[:, -1] = v
            b[self.fresh] = v[self.fresh][:, None, :]
        self.fresh[:] = False

    def state(self) -> dict:
        return {"buf": {k: v.copy() for k, v in self.buf.items()}, "fresh": self.fresh.copy()}

    def load_state(self, s: dict) -> None:
        self.buf = {k: v.copy() for k, v in s["buf"].items()}
        self.fresh = s["fresh"].copy()


def history_block(cfg: SonicConfig, history: History) -> np.ndarray:
    """(N, 930): each history term's block (oldest first), in the configuration's order: the decoder's input
    after the token."""
    return np.concatenate([history.buf[t.base].reshape(history.n, -1) for t in cfg.decoder
                           if t.base != "token_state"], axis=1)


def decoder_observation(cfg: SonicConfig, token: np.ndarray, history: History) -> np.ndarray:
    """(N, 994) float32: the token, then each history term's block (oldest first), in the configuration's
    order."""
    return np.concatenate([token, history_block(cfg, history)], axis=1).astype(np.float32)


class SonicView:
    """GEAR-SONIC's view (softtrack.teacher.CanonicalView's interface): per step the encoder's G1-mode input from
    the reference's future frames and the robot's pelvis orientation, and the decoder's histories pushed from the
    loop's canonical values (pelvis angular velocity, joint angles relative to the default pose, joint
    velocities, the previous action, all as the loop observed them: corrupted where it corrupts) and the gravity
    direction as observed. Its output, (N, encoder size + 930): the encoder's input, then the decoder's input
    after the token; SonicTeacher.act and its PyTorch mirror are functions of it alone."""

    canonical_only = False

    def __init__(self, cfg: SonicConfig, n: int):
        self.cfg, self.n = cfg, n
        self.history = History(n, cfg.history)

    @property
    def size(self) -> int:
        return self.cfg.encoder_size + self.cfg.decoder_size - TOKEN_SIZE

    def observe(self, canonical, pelvis_quat, gravity, refs, rows, last_rows) -> np.ndarray:
        from softtrack.teacher import OBS_SLICES as S

        self.history.push({"his_base_angular_velocity": canonical[:, S["base_ang_vel"]],
                           "his_body_joint_positions": to_isaaclab(canonical[:, S["dof_pos"]]),
                           "his_body_joint_velocities": to_isaaclab(canonical[:, S["dof_vel"]]),
                           "his_last_actions": to_isaaclab(canonical[:, S["actions"]]),
                           "his_gravity_dir": gravity})
        enc = encoder_observation(self.cfg, refs.command[:, :29], refs.command[:, 29:58], refs.root_quat,
                                  np.asarray(rows), np.asarray(last_rows), pelvis_quat)
        return np.concatenate([enc, history_block(self.cfg, self.history)], axis=1).astype(np.float32)

    def reset(self, envs) -> None:
        self.history.reset(envs)

    def state(self) -> dict:
        return self.history.state()

    def load_state(self, s: dict) -> None:
        self.history.load_state(s)

    def replica(self, src) -> "SonicView":
        return SonicView(self.cfg, len(src))

    def load_from(self, view: "SonicView", src) -> None:
        src = np.asarray(src)
        self.history.buf = {k: v[src].copy() for k, v in view.history.buf.items()}
        self.history.fresh = view.history.fresh[src].copy()


# ---- the files ------------------------------------------------------------------------------------------
def _session(path: Path, want_in: str, want_out: str, size: int | None, out_size: int, where: str):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads, so.inter_op_num_threads, so.log_severity_level = 1, 1, 3
    try:
        s = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime's own errors for a file that is not a model
        raise SonicInputError(f"{where}: not a loadable ONNX file ({str(e).splitlines()[0]})") from e
    ins, outs = s.get_inputs(), s.get_outputs()
    if [i.name for i in ins] != [want_in] or [o.name for o in outs] != [want_out]:
        raise SonicInputError(f"{where}: SONIC's {path.stem} takes `{want_in}` and returns `{want_out}`; this file "
                              f"takes {[i.name for i in ins]} and returns {[o.name for o in outs]}")
    if ins[0].type != "tensor(float)" or outs[0].type != "tensor(float)":
        raise SonicInputError(f"{where}: inputs and outputs must be float32 (this file: {ins[0].type}, {outs[0].type})")
    width = ins[0].shape[-1]
    if not isinstance(width, int) or (size is not None and width != size):
        raise SonicInputError(f"{where}: `{want_in}` has width {width}, the observation configuration gives {size}")
    if outs[0].shape[-1] != out_size:
        raise SonicInputError(f"{where}: `{want_out}` has width {outs[0].shape[-1]}, SONIC's is {out_size}")
    return s, int(width)


@dataclass
class SonicTeacher:
    """GEAR-SONIC's encoder and decoder from a user's folder, as softtrack's teacher (docs/teachers.md): a
    function of the input its view (``observer``) builds, through its ONNX sessions (``act``) or their PyTorch
    mirror (``torch_module``). Its identity in every run directory: the layout and each file's SHA256."""
    directory: Path
    layout: str
    config: SonicConfig
    encoder: object
    decoder: object
    hashes: dict
    drive: RobotDrive = field(default_factory=sonic_drive)
    convention: str = "sonic"
    registered: bool = False
    windows: str | None = None

    @property
    def name(self) -> str:
        return f"{PREFIX}{self.directory}"

    @property
    def path(self) -> Path:
        return self.directory / FILES[1]

    @property
    def sha256(self) -> str:
        """One hash of the three files (the decoder, the encoder and the configuration, by their SHA256s)."""
        import hashlib

        return hashlib.sha256("".join(self.hashes[f] for f in FILES).encode()).hexdigest()

    @property
    def drive_note(self) -> str:
        return "GEAR-SONIC's own drive (policy_parameters.hpp; the 7520-22 motor at the hip pitch)"

    def info(self) -> dict:
        return {"teacher": self.name, "teacher_convention": "sonic", "teacher_layout": self.layout,
                "teacher_files": dict(self.hashes), "teacher_file": FILES[1], "teacher_sha256": self.sha256,
                "teacher_drive": self.drive_note, "teacher_registered": False}

    def verify_unchanged(self) -> None:
        from softtrack.teacher import TeacherIntegrityError

        for f, h in self.hashes.items():
            if sha256_file(self.directory / f) != h:
                raise TeacherIntegrityError(f"SONIC file {self.directory / f} changed during the run")

    @property
    def observation_size(self) -> int:
        """The width of its input as its view builds it: the encoder's, then the decoder's after the token."""
        return self.config.encoder_size + self.config.decoder_size - TOKEN_SIZE

    def observer(self, n_envs: int) -> SonicView:
        return SonicView(self.config, n_envs)

    def act(self, x: np.ndarray) -> np.ndarray:
        """Mean action (N, 29) in our joint order from its view's input (N, observation_size): the encoder's
        token, then the decoder, one environment at a time (the published files take batch 1)."""
        x = np.asarray(x, np.float32)
        n, e = len(x), self.config.encoder_size
        tokens = np.concatenate([self.encoder.run(None, {"obs_dict": x[i:i + 1, :e]})[0] for i in range(n)])
        dec = np.concatenate([tokens.reshape(n, -1), x[:, e:]], axis=1)
        raw = np.concatenate([self.decoder.run(None, {"obs_dict": dec[i:i + 1]})[0] for i in range(n)])
        return from_isaaclab(raw)

    def torch_module(self):
        """The same map as ``act`` in PyTorch, batched: both files' graphs interpreted with torch operators
        (softtrack.teacher.torch_teacher_from_onnx; an operator it does not know is refused by name)."""
        import torch

        from softtrack.teacher import torch_teacher_from_onnx

        enc = torch_teacher_from_onnx(self.directory / FILES[0], self.hashes[FILES[0]], ("obs_dict", "encoded_tokens"))
        dec = torch_teacher_from_onnx(self.directory / FILES[1], self.hashes[FILES[1]], ("obs_dict", "action"))
        width, order = self.config.encoder_size, list(ISAACLAB_OF_MUJOCO)

        class SonicMirror(torch.nn.Module):
            def __init__(self):
                super().__init__()
                self.encoder, self.decoder = enc, dec
                self.register_buffer("order", torch.as_tensor(order, dtype=torch.long))

            def forward(self, x):
                token = self.encoder(x[..., :width]).reshape(*x.shape[:-1], TOKEN_SIZE)
                return self.decoder(torch.cat([token, x[..., width:]], dim=-1)).index_select(-1, self.order)

        module = SonicMirror()
        for p in module.parameters():
            p.requires_grad_(False)
        return module


def load_sonic(spec: str) -> SonicTeacher:
    """The teacher of ``sonic:DIR``: the files checked (names, input and output names, widths, dtypes) and the
    layout named, each refusal one line."""
    d = Path(spec[len(PREFIX):]).expanduser()
    where = f"--teacher {spec}"
    if not d.is_dir():
        raise SonicInputError(f"{where}: no such folder (it must hold {', '.join(FILES)}; {SONIC_HINT})")
    missing = [f for f in FILES if not (d / f).is_file()]
    if missing:
        raise SonicInputError(f"{where}: missing {', '.join(missing)} (a SONIC layout folder holds {', '.join(FILES)})")
    cfg = read_config(d / FILES[2])
    enc, n_enc = _session(d / FILES[0], "obs_dict", "encoded_tokens", cfg.encoder_size, TOKEN_SIZE, f"{where}: {FILES[0]}")
    dec, _ = _session(d / FILES[1], "obs_dict", "action", cfg.decoder_size, 29, f"{where}: {FILES[1]}")
    if cfg.decoder_size != DECODER_SIZE or cfg.decoder[0].width != TOKEN_SIZE:
        raise SonicInputError(f"{where}: the decoder's terms add up to {cfg.decoder_size}, SONIC's to {DECODER_SIZE}")
    heading = any(parse_term(t, 0, where).base.endswith("_heading") for t in cfg.g1_required)
    layout = LAYOUTS.get(n_enc, "unknown")
    if layout == "sonic_v1_1" and not heading:
        layout = "sonic_release_export"  # a user's own export of the release checkpoint is 1751 wide too
    hashes = {f: sha256_file(d / f) for f in FILES}
    return SonicTeacher(d.resolve(), layout, cfg, enc, dec, hashes)


def expected_shapes(cfg: SonicConfig) -> dict:
    """What `softtrack assets --sonic DIR` prints: each file's input and output, name and shape."""
    return {FILES[0]: {"obs_dict": [1, cfg.encoder_size], "encoded_tokens": [1, TOKEN_SIZE]},
            FILES[1]: {"obs_dict": [1, DECODER_SIZE], "action": [1, 29]}}


def is_sonic(spec: str | None) -> bool:
    return bool(spec) and str(spec).startswith(PREFIX)


__all__ = ["PREFIX", "SonicTeacher", "SonicView", "load_sonic", "is_sonic", "sonic_drive", "encoder_observation",
           "decoder_observation", "History", "read_config", "ISAACLAB_JOINT_NAMES"]
