"""Teacher adapters: any frozen G1 tracking policy exported as ONNX, put under the residual.

Inside softtrack every joint-indexed quantity is in ``robot.JOINT_NAMES`` order and the teacher's
input is the *canonical* 154 values of ``softtrack.teacher.OBS_SLICES`` (the holosoma layout: the
environment builds exactly these). An adapter is what a teacher needs beyond that:

- its input, gathered from the canonical values (terms in its own order, joints in its own order);
- its output mapped back to our joint order, in its own normalized units (target = default +
  action_scale * action, with the teacher's action scale and default pose);
- its PD drive (stiffness, damping, action scale, default pose) from its metadata, given to the host
  as a ``robot.Drive`` (None when it equals the report's section 5.1 drive to 1e-6, as both holosoma
  teachers do: then nothing about the simulation changes);
- its identity (name, file, SHA256, convention, drive source) for every run directory.

Conventions:

``holosoma``  metadata ``dof_names``, ``kp``, ``kd`` (holosoma's WBT exports); 154 inputs in
              alphabetical term order (actions, base_ang_vel, dof_pos, dof_vel, motion_command,
              motion_ref_ori_b). Action scale: the metadata's ``action_scale`` if present, else,
              as holosoma-inference resolves it for its ``wbt`` task (action_scales_by_effort_limit_
              over_p_gain = True), its robot config's per-joint 0.25 * effort / Kp table -- except a
              file with a tanh-bounded head (FastSAC): holosoma's FastSAC agent bounds the head at
              (range from the default pose to the farther URDF limit) / control.action_scale, so the
              scale is read back from the bounds and the URDF the file embeds (1.0 rad per unit for
              the shipped FastSAC teacher, on all 29 joints: its actions are joint offsets in radians,
              holosoma-inference's wbt policy_action_scale). Default pose: the robot config's
              ``default_dof_angles``. Both config files are pinned assets read as data (Python
              literals, never imported).
``mjlab``     the metadata keys of mjlab's tracking exporter: ``joint_names``, ``joint_stiffness``,
              ``joint_damping``, ``default_joint_pos``, ``action_scale`` (a list or one number) and
              ``observation_names`` (CSV strings or JSON lists); inputs in ``observation_names``
              order with mjlab's term sizes. Its anchor body is the torso (mjlab's G1 tracking
              task), as ours. The terms that need state estimation (``motion_anchor_pos_b``,
              ``base_lin_vel``) are not in the canonical input: such an export is refused, naming
              them (mjlab's "no state estimation" G1 variant fits).

Anything else is refused with one line saying what is missing.
"""

from __future__ import annotations

import ast
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from softtrack import assets
from softtrack.errors import InputError
from softtrack.robot import JOINT_NAMES, G1Spec
from softtrack.robot import Drive as RobotDrive
from softtrack.teacher import (
    DEFAULT_TEACHER,
    OBS_SIZE,
    OBS_SLICES,
    CanonicalView,
    OnnxTeacher,
    known_teacher,
    teacher_asset,
    teacher_registry,
    torch_teacher_from_onnx,
)

HOLOSOMA_ROBOT_CONFIG = ("holosoma-inference==0.1.3", "holosoma_inference/config/config_values/robot.py")
HOLOSOMA_TASK_CONFIG = ("holosoma-inference==0.1.3", "holosoma_inference/config/config_values/task.py")
DRIVE_MATCH_RTOL = 1e-6
"""A teacher drive within this relative difference of the report's is the report's (bit-identical runs)."""

HOLOSOMA_TERMS = (("actions", 29), ("base_ang_vel", 3), ("dof_pos", 29), ("dof_vel", 29),
                  ("motion_command", 58), ("motion_ref_ori_b", 6))
MJLAB_TERMS = {"command": "motion_command", "motion_anchor_ori_b": "motion_ref_ori_b",
               "motion_ref_ori_b": "motion_ref_ori_b", "base_ang_vel": "base_ang_vel", "joint_pos": "dof_pos",
               "joint_vel": "dof_vel", "actions": "actions"}
"""mjlab observation term -> the canonical term with the same values."""
MJLAB_STATE_ESTIMATION_TERMS = ("motion_anchor_pos_b", "motion_ref_pos_b", "base_lin_vel")
MJLAB_KEYS = ("joint_names", "joint_stiffness", "joint_damping", "default_joint_pos", "action_scale",
              "observation_names")
HOLOSOMA_KEYS = ("dof_names", "kp", "kd")
JOINT_TERMS = {"actions": 1, "dof_pos": 1, "dof_vel": 1, "motion_command": 2}
"""Canonical terms indexed by joint (motion_command: joint angles, then joint velocities)."""


class TeacherInputError(InputError):
    """A --teacher that names no known teacher, or a file no adapter fits."""


@dataclass
class Teacher:
    """A frozen tracking teacher behind its adapter (see the module docstring)."""
    name: str
    convention: str
    session: OnnxTeacher
    joint_names: tuple[str, ...]
    in_index: np.ndarray | None
    """For each of the file's inputs, the canonical column it reads (None: the canonical layout itself)."""
    out_index: np.ndarray | None
    """For each of our joints, the file's action column (None: our joint order)."""
    drive: RobotDrive | None
    drive_note: str
    registered: bool = False
    windows: str | None = None

    @property
    def path(self) -> Path:
        return self.session.path

    @property
    def sha256(self) -> str:
        return self.session.sha256

    observation_size = OBS_SIZE
    """The width of the teacher's input as its view builds it (the canonical 154 values)."""

    def observer(self, n_envs: int) -> CanonicalView:
        """The view that builds this teacher's input for ``n_envs`` environments (softtrack.teacher.CanonicalView:
        the canonical values themselves)."""
        return CanonicalView(n_envs)

    def teacher_input(self, canonical: np.ndarray) -> np.ndarray:
        """The file's own input (N, input_size) from the canonical (N, 154) values."""
        return canonical if self.in_index is None else canonical[:, self.in_index]

    def to_joint_order(self, raw: np.ndarray) -> np.ndarray:
        """The file's actions (N, 29) in our joint order."""
        return raw if self.out_index is None else raw[:, self.out_index]

    def act(self, canonical: np.ndarray) -> np.ndarray:
        """Mean action (N, 29) in our joint order, through the ONNX session (evaluation)."""
        return self.to_joint_order(self.session.act(self.teacher_input(np.asarray(canonical, np.float32))))

    def torch_module(self):
        """The same map as ``act`` in PyTorch, batched (the residual's frozen teacher)."""
        inner = torch_teacher_from_onnx(self.path, self.sha256)
        if self.in_index is None and self.out_index is None:
            return inner
        return _Mapped(inner, self.in_index, self.out_index)

    def verify_unchanged(self) -> None:
        self.session.verify_unchanged()

    def info(self) -> dict:
        """What every run directory records about its teacher."""
        return {"teacher": self.name, "teacher_convention": self.convention, "teacher_file": self.path.name,
                "teacher_sha256": self.sha256, "teacher_drive": self.drive_note,
                "teacher_registered": self.registered}


def _Mapped(inner, in_index, out_index):
    import torch

    class Mapped(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.inner = inner
            self.register_buffer("in_index", None if in_index is None else torch.as_tensor(in_index, dtype=torch.long))
            self.register_buffer("out_index", None if out_index is None else torch.as_tensor(out_index, dtype=torch.long))

        def forward(self, obs):
            x = obs if self.in_index is None else obs.index_select(-1, self.in_index)
            y = self.inner(x)
            return y if self.out_index is None else y.index_select(-1, self.out_index)

    return Mapped()


# ---- metadata parsing ------------------------------------------------------------------------
def _values(raw, key: str, where: str) -> list:
    """A metadata value as a list: JSON list / number, or mjlab's CSV string."""
    if isinstance(raw, (list, tuple)):
        return list(raw)
    if isinstance(raw, (int, float)):
        return [raw]
    if isinstance(raw, str):
        text = raw.strip()
        if text.startswith("["):
            try:
                return list(json.loads(text))
            except json.JSONDecodeError:
                return list(ast.literal_eval(text))
        return [t.strip() for t in text.split(",") if t.strip()]
    raise TeacherInputError(f"{where}: metadata {key} is {type(raw).__name__}, not a list")


def _floats(raw, key: str, where: str, n: int) -> np.ndarray:
    v = _values(raw, key, where)
    try:
        out = np.array([float(x) for x in v])
    except ValueError as e:
        raise TeacherInputError(f"{where}: metadata {key} is not numeric ({e})") from e
    if out.size == 1 and n > 1 and key == "action_scale":
        out = np.full(n, out[0])
    if out.size != n or not np.isfinite(out).all():
        raise TeacherInputError(f"{where}: metadata {key} has {out.size} values (or non-finite ones), need {n}")
    return out


def _joint_maps(names, where: str) -> np.ndarray:
    """For each of the file's joints, our index; refused unless the names are our 29 joints."""
    names = tuple(str(n) for n in names)
    missing = sorted(set(JOINT_NAMES) - set(names))
    extra = sorted(set(names) - set(JOINT_NAMES))
    if missing or extra or len(names) != len(JOINT_NAMES):
        raise TeacherInputError(f"{where}: joint names are not the G1's 29 (missing {missing[:4]}, unknown {extra[:4]})")
    return np.array([JOINT_NAMES.index(n) for n in names])


def _input_index(terms: list[tuple[str, int]], ours: np.ndarray) -> np.ndarray | None:
    """Canonical column of each file input for canonical terms in the given order with the file's
    joint order (``ours[k]`` = our index of the file's joint k)."""
    cols = []
    for term, size in terms:
        s = OBS_SLICES[term]
        blocks = JOINT_TERMS.get(term, 0)
        if blocks:
            for b in range(blocks):
                cols.extend(s.start + b * 29 + ours)
        else:
            cols.extend(range(s.start, s.stop))
    idx = np.array(cols)
    return None if np.array_equal(idx, np.arange(OBS_SIZE)) else idx


def _drive(kp, kd, scale, default, source: str, ours: np.ndarray) -> tuple[RobotDrive | None, str]:
    """The drive in our joint order; None (the report's) when it matches the report's within 1e-6."""
    inv = np.argsort(ours)  # our joint i is the file's joint inv[i]
    kp, kd, scale, default = (np.asarray(a, float)[inv] for a in (kp, kd, scale, default))
    ref = G1Spec()
    pairs = ((kp, ref.kp), (kd, ref.kd), (scale, ref.action_scale), (default, ref.default_pos))
    worst = max(float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-9))) if np.any(b) else float(np.max(np.abs(a)))
                for a, b in pairs)
    if worst <= DRIVE_MATCH_RTOL:
        return None, f"report section 5.1 (the teacher's {source} match it: max relative difference {worst:.1e})"
    return (RobotDrive(tuple(kp), tuple(kd), tuple(scale), tuple(default), source=source),
            f"the teacher's own {source} (max relative difference from the report's {worst:.2g})")


def _literal_assignments(path: Path) -> dict:
    """Module-level literals of a config file, read as data: NAME = literal, and NAME = Call(kw=literal)."""
    tree = ast.parse(path.read_text())
    out: dict = {}
    for node in tree.body:
        if not (isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name)):
            continue
        name, value = node.targets[0].id, node.value
        if isinstance(value, ast.Call):
            kws = {}
            for kw in value.keywords:
                if kw.arg is None:
                    continue
                try:
                    kws[kw.arg] = ast.literal_eval(kw.value)
                except ValueError:
                    if isinstance(kw.value, ast.Name):
                        kws[kw.arg] = ("name", kw.value.id)
            out[name] = kws
        else:
            try:
                out[name] = ast.literal_eval(value)
            except ValueError:
                pass
    return out


def holosoma_inference_wbt_config() -> dict:
    """What holosoma-inference's G1 WBT configuration says about action scale and default pose (read
    from its pinned config files): per joint in its robot config's ``dof_names`` order."""
    robot = _literal_assignments(assets.asset_path(HOLOSOMA_ROBOT_CONFIG))
    task = _literal_assignments(assets.asset_path(HOLOSOMA_TASK_CONFIG))
    g1, wbt = robot["g1_29dof"], task["wbt"]
    scale_ref = g1.get("default_per_joint_action_scale")
    per_joint = robot[scale_ref[1]] if isinstance(scale_ref, tuple) and scale_ref[0] == "name" else scale_ref
    return {"dof_names": tuple(g1["dof_names"]), "default_dof_angles": tuple(g1["default_dof_angles"]),
            "per_joint_action_scale": tuple(per_joint) if per_joint is not None else None,
            "action_scales_by_effort_limit_over_p_gain": bool(wbt.get("action_scales_by_effort_limit_over_p_gain")),
            "policy_action_scale": float(wbt.get("policy_action_scale", 1.0))}


# ---- the adapters ----------------------------------------------------------------------------
def tanh_head_bound(path: Path, sha256: str | None = None) -> np.ndarray | None:
    """The per-action bound b of a tanh-bounded head (actions = tanh(.) * b + bias), else None.

    Reading the graph needs the ``onnx`` package, whose import costs about 2 s here (its ml_dtypes); with
    the file's ``sha256`` the answer is kept in the cache (``teacher_heads/SHA256.json``), so every later
    process reads it there. A cache entry names the file's SHA256, so it cannot describe another file."""
    cache = assets.cache_root() / "teacher_heads" / f"{sha256}.json" if sha256 else None
    if cache is not None and cache.is_file():
        try:
            entry = json.loads(cache.read_text())
            if entry.get("sha256") == sha256:
                return None if entry["bound"] is None else np.asarray(entry["bound"], float)
        except (OSError, ValueError, KeyError):
            pass  # an unreadable entry is recomputed and replaced
    import onnx
    from onnx import numpy_helper

    g = onnx.load(str(path)).graph
    init = {t.name: numpy_helper.to_array(t) for t in g.initializer}
    bound = None
    for n in g.node:
        if n.op_type != "Tanh" or bound is not None:
            continue
        for m in g.node:
            if m.op_type == "Mul" and n.output[0] in m.input:
                other = [i for i in m.input if i != n.output[0]]
                if other and other[0] in init:
                    bound = np.asarray(init[other[0]], float).reshape(-1)
                    break
    if cache is not None:
        from softtrack.provenance import atomic_write_text

        cache.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(cache, json.dumps({"sha256": sha256, "bound": None if bound is None else bound.tolist()}))
    return bound


def fastsac_action_scale(md: dict, bound: np.ndarray, ours: np.ndarray, default_file: np.ndarray, where: str
                         ) -> np.ndarray:
    """holosoma's FastSAC agent bounds its tanh head per joint at max(|lower - default|, |upper - default|)
    / control.action_scale (fast_sac_agent._compute_action_boundaries), with the limits of the URDF it
    embeds as metadata. So the environment's action scale is that range over the file's bound; it must
    be one number for all joints (holosoma's control.action_scale is a scalar)."""
    import xml.etree.ElementTree as ET

    if "robot_urdf" not in md or bound.size != 29:
        raise TeacherInputError(f"{where}: a tanh-bounded holosoma head needs metadata robot_urdf (joint limits) "
                                "or action_scale")
    limits = {j.get("name"): j.find("limit") for j in ET.fromstring(md["robot_urdf"]).iter("joint")}
    names = [JOINT_NAMES[i] for i in ours]
    lo = np.array([float(limits[j].get("lower")) for j in names])
    hi = np.array([float(limits[j].get("upper")) for j in names])
    scale = np.maximum(np.abs(lo - default_file), np.abs(hi - default_file)) / bound
    if not np.allclose(scale, scale[0], rtol=1e-6, atol=0):
        raise TeacherInputError(f"{where}: its tanh bounds give no single action scale "
                                f"({scale.min():.4g} to {scale.max():.4g}); give metadata action_scale")
    return np.full(29, float(np.round(scale[0], 6)))


def _metadata(session: OnnxTeacher, name: str, convention: str, keys: tuple[str, ...]) -> tuple[str, dict]:
    """(where, metadata) after the convention's keys are all there."""
    where, md = f"teacher {name}", session.metadata
    missing = [k for k in keys if k not in md]
    if missing:
        raise TeacherInputError(f"{where}: {convention} metadata lacks {', '.join(missing)}")
    return where, md


def _adapter(name: str, convention: str, session: OnnxTeacher, ours: np.ndarray, terms, drive_arrays,
             source: str) -> Teacher:
    """The Teacher for a file whose joints are ``ours`` (our index of each file joint), whose input is the
    canonical ``terms`` in order and whose drive is (kp, kd, scale, default) in the file's joint order."""
    drive, note = _drive(*drive_arrays, source, ours)
    out_index = None if np.array_equal(ours, np.arange(29)) else np.argsort(ours)
    return Teacher(name, convention, session, tuple(JOINT_NAMES[i] for i in ours), _input_index(list(terms), ours),
                   out_index, drive, note)


def holosoma_adapter(session: OnnxTeacher, name: str) -> Teacher:
    where, md = _metadata(session, name, "holosoma", HOLOSOMA_KEYS)
    if session.input_size != OBS_SIZE:
        raise TeacherInputError(f"{where}: holosoma WBT teachers take {OBS_SIZE} inputs, this file {session.input_size}")
    ours = _joint_maps(_values(md["dof_names"], "dof_names", where), where)
    kp = _floats(md["kp"], "kp", where, 29)
    kd = _floats(md["kd"], "kd", where, 29)
    cfg = holosoma_inference_wbt_config()
    cfg_index = _joint_maps(cfg["dof_names"], "holosoma-inference robot config")
    to_file = [list(cfg_index).index(i) for i in ours]  # config joint index of each file joint
    head = None if "action_scale" in md else tanh_head_bound(session.path, session.sha256)
    if "action_scale" in md:
        scale, scale_from = _floats(md["action_scale"], "action_scale", where, 29), "metadata action_scale"
    elif head is not None:
        scale = fastsac_action_scale(md, head, ours, np.asarray(cfg["default_dof_angles"], float)[to_file], where)
        scale_from = (f"action scale {scale[0]:g} from the file's tanh bounds (holosoma FastSAC: bound = max range "
                      "from the default pose to a URDF limit / control.action_scale)")
    elif cfg["action_scales_by_effort_limit_over_p_gain"] and cfg["per_joint_action_scale"]:
        scale = np.asarray(cfg["per_joint_action_scale"], float)[to_file]
        scale_from = "holosoma-inference wbt per-joint action scale (0.25 effort / Kp)"
    else:
        scale, scale_from = np.full(29, cfg["policy_action_scale"]), "holosoma-inference wbt policy_action_scale"
    default = np.asarray(cfg["default_dof_angles"], float)[to_file]
    return _adapter(name, "holosoma", session, ours, HOLOSOMA_TERMS, (kp, kd, scale, default),
                    f"metadata kp/kd, {scale_from}, holosoma-inference default_dof_angles")


def mjlab_adapter(session: OnnxTeacher, name: str) -> Teacher:
    where, md = _metadata(session, name, "mjlab", MJLAB_KEYS)
    ours = _joint_maps(_values(md["joint_names"], "joint_names", where), where)
    terms = [str(t) for t in _values(md["observation_names"], "observation_names", where)]
    needs = [t for t in terms if t in MJLAB_STATE_ESTIMATION_TERMS]
    if needs:
        raise TeacherInputError(f"{where}: its observations need {', '.join(needs)} (state estimation), which the "
                                "teacher input does not carry; export mjlab's G1 tracking task without state estimation")
    unknown = [t for t in terms if t not in MJLAB_TERMS]
    if unknown:
        raise TeacherInputError(f"{where}: unknown observation terms {unknown} (known: {', '.join(MJLAB_TERMS)})")
    canon = [(MJLAB_TERMS[t], OBS_SLICES[MJLAB_TERMS[t]].stop - OBS_SLICES[MJLAB_TERMS[t]].start) for t in terms]
    size = sum(n for _, n in canon)
    if size != session.input_size:
        raise TeacherInputError(f"{where}: observation_names add up to {size} values, the file takes {session.input_size}")
    kp = _floats(md["joint_stiffness"], "joint_stiffness", where, 29)
    kd = _floats(md["joint_damping"], "joint_damping", where, 29)
    scale = _floats(md["action_scale"], "action_scale", where, 29)
    default = _floats(md["default_joint_pos"], "default_joint_pos", where, 29)
    return _adapter(name, "mjlab", session, ours, canon, (kp, kd, scale, default),
                    "metadata joint_stiffness/joint_damping/action_scale/default_joint_pos")


ADAPTERS = {"holosoma": (HOLOSOMA_KEYS, holosoma_adapter), "mjlab": (MJLAB_KEYS, mjlab_adapter)}


def windows_teacher(teacher, spec: str | None) -> str:
    """Whose window sets (``--clips dev|train|reserved``) a run over this teacher uses: a registered teacher's
    own; GEAR-SONIC (a generalist) the default teacher's dance; any other file the name it was given by."""
    if teacher.registered:
        return teacher.name
    return DEFAULT_TEACHER if teacher.convention == "sonic" else (spec or DEFAULT_TEACHER)


def record_identity(config_json: Path, teacher) -> None:
    """Files the user pointed at (GEAR-SONIC's folder): their layout and SHA256s written beside the settings in a
    run's config.json (``teacher_identity``); a registered or single-file teacher's hash is in the run already."""
    if teacher.convention != "sonic":
        return
    from softtrack.provenance import write_json

    written = json.loads(Path(config_json).read_text())
    write_json(Path(config_json), {**written, "teacher_identity": teacher.info()})


def load_teacher(spec: str | None = None) -> Teacher:
    """The teacher a ``--teacher NAME|PATH`` names (None: the default), behind its adapter."""
    spec = spec or DEFAULT_TEACHER
    if spec.startswith("sonic:"):
        from softtrack.policy.sonic import load_sonic

        return load_sonic(spec)
    entry = known_teacher(spec)
    if entry is not None:
        session = OnnxTeacher(teacher_asset(spec))
        conv = entry["convention"]
        teacher = ADAPTERS[conv][1](session, spec)
        teacher.registered, teacher.windows = True, entry["windows"]
        return teacher
    path = Path(spec)
    if not path.is_file():
        names = ", ".join(teacher_registry()["teachers"])
        raise TeacherInputError(f"--teacher {spec!r} is neither a known teacher ({names}) nor an ONNX file")
    try:
        session = OnnxTeacher(path=path)
    except Exception as e:  # onnxruntime's own errors for a file that is not a model
        raise TeacherInputError(f"--teacher {path}: not a loadable ONNX tracking policy ({str(e).splitlines()[0]})") from e
    md = session.metadata
    for conv, (keys, make) in ADAPTERS.items():
        if keys[0] in md:
            return make(session, path.stem)
    raise TeacherInputError(f"--teacher {path}: its metadata fits no adapter (holosoma needs {', '.join(HOLOSOMA_KEYS)}; "
                            f"mjlab needs {', '.join(MJLAB_KEYS)}); it has {', '.join(sorted(md)) or 'none'}")
