"""The frozen pretrained tracking teacher (holosoma PPO whole-body tracker, ONNX).

Observation (docs/engine-facts.md §3): terms in alphabetical order, history 1, scales 1, clip +-100:
  0:29    actions            previous raw policy output (after the +-100 clip)
  29:32   base_ang_vel       pelvis angular velocity in the pelvis frame
  32:61   dof_pos            joint angles minus the default pose
  61:90   dof_vel            joint velocities
  90:148  motion_command     reference joint angles (29), then reference joint velocities (29)
  148:154 motion_ref_ori_b   first two columns of R(robot torso^-1 * reference torso), row-major
The action is normalized: target = default + scale * clip(a).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from softtrack import assets
from softtrack.errors import RunError
from softtrack.hashing import sha256_file
from softtrack.rotations import quat_conj, quat_mul, quat_to_matrix

OBS_SIZE = 154
OBS_CLIP = 100.0
OBS_SLICES = {
    "actions": slice(0, 29), "base_ang_vel": slice(29, 32), "dof_pos": slice(32, 61),
    "dof_vel": slice(61, 90), "motion_command": slice(90, 148), "motion_ref_ori_b": slice(148, 154),
}
"""The one declaration of the teacher's input layout: every builder (evaluation, training, tests) writes
these slices by name."""
OBS_PROPRIO = slice(OBS_SLICES["base_ang_vel"].start, OBS_SLICES["dof_vel"].stop)
"""base_ang_vel, dof_pos and dof_vel: contiguous, so one gather fills them."""


TEACHERS_FILE = "teachers.json"


class TeacherIntegrityError(RunError):
    """The teacher file or weights differ from the pinned, frozen ones."""


def teacher_registry() -> dict:
    """data/teachers.json: the teachers known by name, the default, their files and clip sets."""
    from importlib import resources

    return json.loads(resources.files("softtrack").joinpath("data", TEACHERS_FILE).read_text())


DEFAULT_TEACHER: str = teacher_registry()["default"]


def known_teacher(name: str) -> dict | None:
    """The registry entry of a teacher name (None if the name is not registered)."""
    return teacher_registry()["teachers"].get(name)


def teacher_asset(name: str) -> tuple[str, str]:
    """The pinned asset of a registered teacher."""
    entry = known_teacher(name)
    if entry is None:
        raise KeyError(name)
    return getattr(assets, entry["asset"])


def motion_ref_ori_b(robot_torso_quat: np.ndarray, ref_torso_quat: np.ndarray) -> np.ndarray:
    """First two columns of R(robot^-1 * ref), flattened row-major: [R00, R01, R10, R11, R20, R21]."""
    rel = quat_mul(quat_conj(robot_torso_quat), ref_torso_quat)
    return quat_to_matrix(rel)[..., :, :2].reshape(*rel.shape[:-1], 6)


def build_observation(prev_action, base_ang_vel_b, joint_pos_rel, joint_vel, ref_joint_pos, ref_joint_vel,
                      robot_torso_quat, ref_torso_quat) -> np.ndarray:
    """The teacher's 154 values for a batch (N, ...) of states, in its alphabetical term order."""
    obs = np.concatenate([
        np.clip(prev_action, -OBS_CLIP, OBS_CLIP), base_ang_vel_b, joint_pos_rel, joint_vel,
        ref_joint_pos, ref_joint_vel, motion_ref_ori_b(robot_torso_quat, ref_torso_quat),
    ], axis=-1)
    return np.clip(obs, -OBS_CLIP, OBS_CLIP)


class CanonicalView:
    """What a teacher reads at a control step, for a teacher whose input is the canonical 154 values (every ONNX
    adapter of policy/teachers.py): the observation itself, nothing kept between steps.

    A teacher's *view* is the one place its own input is built from what the loop observed; the loops (the
    evaluation's, the training environment's, the planner's trials) hold one per environment batch and pass its
    output to the teacher, which is then a function of that input alone (``act``, its PyTorch mirror). The
    interface (GEAR-SONIC's view, policy/sonic.py, has state: its histories):

    - ``size``: the width of the teacher's input; ``canonical_only``: True where the input is the canonical values
      themselves (the loops then skip building the rest, which is on their hot paths: the planner's trials);
    - ``observe(canonical, pelvis_quat, gravity, refs, rows, last_rows)``: this step's input (N, size), once per
      step (a stateful view pushes the step into its histories); ``canonical`` (N, 154) as the loop built it
      (corrupted or not), ``pelvis_quat`` (N, 4) wxyz, ``gravity`` (N, 3) the gravity direction in the pelvis
      frame as observed, ``refs`` the reference tables (command, root_quat), ``rows``/``last_rows`` (N,) each
      environment's row now and its clip's last row;
    - ``reset(envs)`` at an episode start, ``state()``/``load_state(s)`` for exact resume;
    - ``replica(src)``: a view of ``len(src)`` environments, and ``load_from(view, src)``: environment i takes
      the state of ``view``'s environment ``src[i]`` (the planner's trials)."""

    size = OBS_SIZE
    canonical_only = True

    def __init__(self, n: int = 0):
        self.n = n

    def observe(self, canonical, pelvis_quat=None, gravity=None, refs=None, rows=None, last_rows=None):
        return canonical

    def reset(self, envs) -> None:
        pass

    def state(self):
        return None

    def load_state(self, s) -> None:
        pass

    def replica(self, src) -> "CanonicalView":
        return CanonicalView(len(src))

    def load_from(self, view, src) -> None:
        pass


@dataclass
class OnnxTeacher:
    """onnxruntime session on a teacher file: a pinned asset (checked against its SHA256 at load) or,
    with ``path``, any ONNX file (its SHA256 is read and recorded). Its own input is ``obs`` (batch 1,
    ``input_size`` values) plus ``time_step``; ``act`` takes inputs already in the file's layout
    (policy.teachers maps the canonical 154 values to it)."""
    asset: tuple[str, str] = assets.TEACHER_PPO
    threads: int = 1
    path: Path | None = None

    def __post_init__(self):
        import onnxruntime as ort

        if self.path is None:
            self.path = assets.asset_path(self.asset)  # verifies the SHA256
            self.sha256 = assets.asset_sha256(self.asset)
        else:
            self.path = Path(self.path)
            if not self.path.is_file():
                raise TeacherIntegrityError(f"teacher file {self.path} does not exist")
            self.sha256 = sha256_file(self.path)
        so = ort.SessionOptions()
        so.intra_op_num_threads = self.threads
        so.inter_op_num_threads = 1
        so.log_severity_level = 3
        self.session = ort.InferenceSession(str(self.path), so, providers=["CPUExecutionProvider"])
        inputs = {i.name: i.shape for i in self.session.get_inputs()}
        if "obs" not in inputs or "actions" not in {o.name for o in self.session.get_outputs()}:
            raise TeacherIntegrityError(f"{self.path.name}: a tracking teacher takes `obs` and returns `actions` "
                                        f"(inputs {sorted(inputs)})")
        self.input_size = int(inputs["obs"][-1])
        self.output_names = [o.name for o in self.session.get_outputs()]
        self._feeds = {"time_step": np.zeros((1, 1), np.float32)} if "time_step" in inputs else {}
        self._out = ["actions"]

    @cached_property
    def metadata(self) -> dict:
        """The file's metadata, each value parsed as JSON where it is JSON, else kept as text."""
        raw = self.session.get_modelmeta().custom_metadata_map
        out = {}
        for k, v in raw.items():
            try:
                out[k] = json.loads(v)
            except json.JSONDecodeError:
                out[k] = v
        return out

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Raw actions (N, outputs) for inputs (N, input_size) in the file's layout; the file takes batch 1."""
        obs = np.asarray(obs, np.float32).reshape(-1, self.input_size)
        if len(obs) == 1:
            return self.session.run(self._out, {"obs": obs, **self._feeds})[0]
        first = self.session.run(self._out, {"obs": obs[:1], **self._feeds})[0]
        out = np.empty((len(obs), first.shape[-1]), np.float32)
        out[0] = first[0]
        for i in range(1, len(obs)):
            out[i] = self.session.run(self._out, {"obs": obs[i:i + 1], **self._feeds})[0][0]
        return out

    def embedded_reference(self, step: int, names=("joint_pos", "joint_vel", "ref_pos_xyz", "ref_quat_xyzw")
                           ) -> dict[str, np.ndarray]:
        res = self.session.run(list(names), {"obs": np.zeros((1, self.input_size), np.float32),
                                             "time_step": np.array([[step]], np.float32)})
        return {n: r[0] for n, r in zip(names, res)}

    def verify_unchanged(self) -> None:
        if sha256_file(self.path) != self.sha256:
            raise TeacherIntegrityError(f"teacher file {self.path} changed during the run")


class BatchedTeacher:
    """The same weights through the PyTorch mirror: one batched call for all environments.

    Matches onnxruntime within 1e-5 (tested); evaluation uses the ONNX session itself so that
    results never depend on how environments are batched.
    """

    def __init__(self, onnx_teacher: "OnnxTeacher"):
        import torch

        self.onnx = onnx_teacher
        self.path, self.sha256 = onnx_teacher.path, onnx_teacher.sha256
        self.module = torch_teacher_from_onnx(onnx_teacher.path, onnx_teacher.sha256)
        self._torch = torch

    def act(self, obs: np.ndarray) -> np.ndarray:
        with self._torch.no_grad():
            return self.module(self._torch.from_numpy(np.asarray(obs, np.float32))).numpy()

    def verify_unchanged(self) -> None:
        self.onnx.verify_unchanged()


# The ONNX operators a tracking policy's `obs -> actions` path may use. Written here because no
# registry library converts ONNX to PyTorch without torchvision (onnx2torch needs it); this covers
# the normalizer + MLP graphs that rsl_rl / mjlab / holosoma export (Gemm, ELU, LayerNorm spelled
# out as ReduceMean/Pow/Sqrt, SiLU as Sigmoid*x, a tanh-bounded head), nothing more.
def _gemm(x, w, b=None, alpha=1.0, beta=1.0, transA=0, transB=0):
    import torch

    x = x.transpose(-1, -2) if transA else x
    if transB and alpha == 1.0 and beta == 1.0:
        return torch.nn.functional.linear(x, w, b)  # bit-identical to nn.Linear
    y = alpha * (x @ (w.transpose(-1, -2) if transB else w))
    return y if b is None else y + beta * b


def _slice(x, starts, ends, axes=None, steps=None):
    idx = [slice(None)] * x.dim()
    axes = axes.tolist() if axes is not None else list(range(len(starts)))
    steps = steps.tolist() if steps is not None else [1] * len(axes)
    for a, s0, s1, st in zip(axes, starts.tolist(), ends.tolist(), steps):
        idx[a] = slice(int(s0), int(min(s1, 2**62)), int(st))
    return x[tuple(idx)]


def _ops():
    import torch
    import torch.nn.functional as F

    return {
        "Add": lambda a, b: a + b, "Sub": lambda a, b: a - b, "Mul": lambda a, b: a * b, "Div": lambda a, b: a / b,
        "Pow": lambda a, b: torch.pow(a, b), "Sqrt": torch.sqrt, "Neg": torch.neg, "Exp": torch.exp,
        "Tanh": torch.tanh, "Sigmoid": torch.sigmoid, "Relu": F.relu, "Identity": lambda x: x,
        "Elu": lambda x, alpha=1.0: F.elu(x, alpha), "Softplus": F.softplus,
        "Gemm": _gemm, "MatMul": torch.matmul, "Slice": _slice,
        "Concat": lambda *xs, axis: torch.cat(xs, dim=axis),
        "ReduceMean": lambda x, axes=None, keepdims=1: x.mean(dim=[int(a) for a in axes], keepdim=bool(keepdims)),
        "Clip": lambda x, lo=None, hi=None: torch.clamp(x, lo, hi),
    }


def teacher_graph(path: Path, sha256: str | None = None, names: tuple[str, str] = ("obs", "actions")
                  ) -> tuple[list[dict], dict]:
    """The file's ``obs -> actions`` path (``names``: another input and output name) as plain data: (steps,
    constants). A step is {op, inputs, output, attrs} in graph order; constants are the tensors the steps read.
    Refused (TeacherIntegrityError) when
    the path uses an operator not listed above or another input.

    Reading the graph needs the ``onnx`` package (about 2 s to import here); with the file's ``sha256`` the
    result is kept in the cache (``teacher_graphs/SHA256.npz``, written atomically) and read from there by
    every later process. The entry names its SHA256, so it cannot describe another file."""
    cache = assets.cache_root() / "teacher_graphs" / f"{sha256}.npz" if sha256 else None
    if cache is not None and cache.is_file():
        try:
            with np.load(cache, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                if meta["sha256"] == sha256 and meta.get("io", ["obs", "actions"]) == list(names):
                    return meta["steps"], {name: z[f"c{k}"] for k, name in enumerate(meta["consts"])}
        except (OSError, ValueError, KeyError):
            pass  # an unreadable entry is recomputed and replaced
    import onnx
    from onnx import numpy_helper

    model = onnx.load(str(path))
    g = model.graph
    consts = {t.name: numpy_helper.to_array(t) for t in g.initializer}
    producer = {o: n for n in g.node for o in n.output}
    for n in g.node:
        if n.op_type == "Constant":
            consts[n.output[0]] = numpy_helper.to_array(n.attribute[0].t)
    x_name, y_name = names
    needed, stack = [], [y_name]
    seen = set()
    while stack:  # the nodes the actions depend on
        name = stack.pop()
        if name in seen or name in consts or name == x_name or name == "":
            continue
        seen.add(name)
        if name not in producer:
            raise TeacherIntegrityError(f"{Path(path).name}: its {y_name} depend on input {name!r}, not only `{x_name}`")
        node = producer[name]
        needed.append(node)
        stack.extend(node.input)
    order = [n for n in g.node if n in needed and n.op_type != "Constant"]
    unknown = sorted({n.op_type for n in order} - set(_ops()))
    if unknown:
        raise TeacherIntegrityError(f"{Path(path).name}: operators {unknown} on the {x_name} -> {y_name} path are not "
                                    "supported by the PyTorch mirror")
    steps = [{"op": n.op_type, "inputs": list(n.input), "output": n.output[0],
              "attrs": {a.name: _plain(onnx.helper.get_attribute_value(a)) for a in n.attribute}} for n in order]
    used = sorted({i for st in steps for i in st["inputs"] if i in consts})
    used_consts = {name: np.array(consts[name]) for name in used}
    if cache is not None:
        import io

        from softtrack.provenance import atomic_write_bytes

        try:
            meta = json.dumps({"sha256": sha256, "io": list(names), "consts": used, "steps": steps})
        except TypeError:
            return steps, used_consts  # an attribute JSON cannot hold: not cached
        buf = io.BytesIO()
        np.savez(buf, meta=np.array(meta), **{f"c{k}": used_consts[name] for k, name in enumerate(used)})
        atomic_write_bytes(cache, buf.getvalue())
    return steps, used_consts


def _plain(v):
    """An ONNX attribute value as plain JSON data where it is one (bytes as text, numbers, lists)."""
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def torch_teacher_from_onnx(path: Path, sha256: str | None = None, names: tuple[str, str] = ("obs", "actions")):
    """A torch.nn.Module computing the file's ``actions`` from ``obs`` (``names``: other names) for any batch size: the
    graph's nodes on that path (``teacher_graph``), interpreted with torch operators, its tensors as
    frozen buffers."""
    import torch

    steps, consts = teacher_graph(path, sha256, names)
    x_name, y_name = names
    ops = _ops()
    # operator inputs that configure rather than compute (kept as Python values)
    static_inputs = {"Slice": (1, 2, 3, 4), "ReduceMean": (1,)}

    class TorchTeacher(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self._names = {}
            for k, name in enumerate(sorted(consts)):
                buf = f"c{k}"
                self.register_buffer(buf, torch.tensor(np.array(consts[name])))
                self._names[name] = buf
            self._steps = []
            for st in steps:
                static = static_inputs.get(st["op"], ())
                args, kwargs = [], dict(st["attrs"])
                for i, inp in enumerate(st["inputs"]):
                    if i in static:
                        val = consts[inp] if inp else None
                        if st["op"] == "ReduceMean":
                            kwargs["axes"] = val
                        else:
                            args.append(None if val is None else torch.tensor(val))
                    else:
                        args.append(inp)
                self._steps.append((st["op"], ops[st["op"]], args, kwargs, st["output"]))

        def forward(self, obs):
            env = {x_name: obs}
            for op_type, fn, args, kwargs, out in self._steps:
                vals = []
                for a in args:
                    if isinstance(a, str):
                        vals.append(None if a == "" else (env[a] if a in env else getattr(self, self._names[a])))
                    else:
                        vals.append(a)
                if op_type == "Concat":
                    env[out] = fn(*vals, axis=kwargs["axis"])
                elif op_type == "Clip" and kwargs:  # opset < 11: bounds as attributes
                    env[out] = fn(vals[0], kwargs.get("min"), kwargs.get("max"))
                else:
                    env[out] = fn(*vals, **kwargs)
            return env[y_name]

    module = TorchTeacher()
    for p in module.parameters():
        p.requires_grad_(False)
    return module


def tensor_digest(module) -> str:
    """SHA256 over every parameter and buffer of a module (frozen-teacher checks)."""
    from softtrack.hashing import sha256_parts

    return sha256_parts(x for name, t in sorted(list(module.state_dict().items()))
                        for x in (name.encode(), t.detach().cpu().contiguous().numpy().tobytes()))
