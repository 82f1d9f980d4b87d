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


class TeacherIntegrityError(RunError):
    """The teacher file or weights differ from the pinned, frozen ones."""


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


@dataclass
class OnnxTeacher:
    """onnxruntime session on the pinned file; checked against its SHA256 at load."""
    asset: tuple[str, str] = assets.TEACHER_PPO
    threads: int = 1

    def __post_init__(self):
        import onnxruntime as ort

        self.path: Path = assets.asset_path(self.asset)  # verifies the SHA256
        self.sha256 = assets.asset_sha256(self.asset)
        so = ort.SessionOptions()
        so.intra_op_num_threads = self.threads
        so.inter_op_num_threads = 1
        so.log_severity_level = 3
        self.session = ort.InferenceSession(str(self.path), so, providers=["CPUExecutionProvider"])
        self._ts = np.zeros((1, 1), np.float32)
        self._out = ["actions"]

    @cached_property
    def metadata(self) -> dict:
        raw = self.session.get_modelmeta().custom_metadata_map
        out = {}
        for k, v in raw.items():
            try:
                out[k] = json.loads(v)
            except json.JSONDecodeError:
                out[k] = v
        return out

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Raw normalized action (N, 29) for observations (N, 154); the file takes batch 1."""
        obs = np.asarray(obs, np.float32).reshape(-1, OBS_SIZE)
        if len(obs) == 1:
            return self.session.run(self._out, {"obs": obs, "time_step": self._ts})[0]
        out = np.empty((len(obs), 29), np.float32)
        for i in range(len(obs)):
            out[i] = self.session.run(self._out, {"obs": obs[i:i + 1], "time_step": self._ts})[0][0]
        return out

    def embedded_reference(self, step: int) -> dict[str, np.ndarray]:
        names = ["joint_pos", "joint_vel", "ref_pos_xyz", "ref_quat_xyzw"]
        res = self.session.run(names, {"obs": np.zeros((1, OBS_SIZE), np.float32),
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
        self.module = torch_teacher_from_onnx(onnx_teacher.path)
        self._torch = torch

    def act(self, obs: np.ndarray) -> np.ndarray:
        with self._torch.no_grad():
            return self.module(self._torch.from_numpy(np.asarray(obs, np.float32))).numpy()

    def verify_unchanged(self) -> None:
        self.onnx.verify_unchanged()


def torch_teacher_from_onnx(path: Path):
    """A torch.nn.Module with the ONNX initializers: (x - mean) / std -> 3 x (Linear, ELU) -> Linear."""
    import onnx
    import torch
    from onnx import numpy_helper

    model = onnx.load(str(path))
    init = {t.name: numpy_helper.to_array(t) for t in model.graph.initializer}
    nodes = model.graph.node
    sub = next(n for n in nodes if n.op_type == "Sub" and n.input[0] == "obs")
    div = next(n for n in nodes if n.op_type == "Div" and n.input[0] == sub.output[0])
    gemms = [n for n in nodes if n.op_type == "Gemm"]
    acts = [n.op_type for n in nodes if n.op_type in ("Elu", "Relu", "Tanh", "Sigmoid")]
    if acts != ["Elu"] * (len(gemms) - 1):
        raise TeacherIntegrityError(f"unexpected teacher graph activations {acts}")

    class TorchTeacher(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.register_buffer("obs_mean", torch.tensor(init[sub.input[1]]).reshape(-1))
            self.register_buffer("obs_div", torch.tensor(init[div.input[1]]).reshape(-1))
            layers = []
            for k, g in enumerate(gemms):
                w, b = init[g.input[1]], init[g.input[2]]
                lin = torch.nn.Linear(w.shape[1], w.shape[0])
                with torch.no_grad():
                    lin.weight.copy_(torch.tensor(w))
                    lin.bias.copy_(torch.tensor(b))
                layers.append(lin)
                if k < len(gemms) - 1:
                    layers.append(torch.nn.ELU())
            self.net = torch.nn.Sequential(*layers)
            for p in self.parameters():
                p.requires_grad_(False)

        def forward(self, obs):
            return self.net((obs - self.obs_mean) / self.obs_div)

    return TorchTeacher()


def tensor_digest(module) -> str:
    """SHA256 over every parameter and buffer of a module (frozen-teacher checks)."""
    from softtrack.hashing import sha256_parts

    return sha256_parts(x for name, t in sorted(list(module.state_dict().items()))
                        for x in (name.encode(), t.detach().cpu().contiguous().numpy().tobytes()))
