"""A trained checkpoint as an evaluation policy: the frozen ONNX teacher + the residual, mean actions.

Inside the evaluation runner (eval.rollout.TrackingRunner) it sees exactly what ``--policy
teacher`` sees (the teacher's 154 values, corrupted as in training unless --no-obs-noise, the same
ONNX session), and builds the
actor's 967 values from the runner's state with the same functions as training
(env.observations): history, teacher mean, kinematic feedback.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from softtrack.env import observations as O


class ResidualPolicy:
    def __init__(self, checkpoint: Path, onnx_teacher):
        import torch

        from softtrack.policy.checkpoint import ankle_pitch_offset, build_actor, load_checkpoint
        from softtrack.policy.teacher import TeacherIntegrityError, torch_teacher_from_onnx
        from softtrack.provenance import sha256_file as file_sha256

        ck = load_checkpoint(checkpoint)
        if ck["teacher_sha256"] != onnx_teacher.sha256:
            raise TeacherIntegrityError(f"{checkpoint} was trained over teacher {ck['teacher_sha256'][:12]}, "
                                        f"not the pinned {onnx_teacher.sha256[:12]}")
        self.teacher = onnx_teacher
        self.offset = float(ck.get("teacher_ankle_offset", 0.0))
        self.actor = build_actor(torch_teacher_from_onnx(onnx_teacher.path), self.offset)
        self.actor.load_residual(ck["residual"])
        self.actor.eval()
        self._torch = torch
        self._offset_vec = ankle_pitch_offset(self.offset)
        self.info = {"policy": "residual", "checkpoint": str(checkpoint), "checkpoint_sha256": file_sha256(checkpoint),
                     "rollout": ck["rollout"], "teacher_file": onnx_teacher.path.name,
                     "teacher_sha256": onnx_teacher.sha256, "teacher_ankle_offset": self.offset}
        self.runner = None
        self.parts: list[tuple[np.ndarray, np.ndarray]] = []  # (teacher mean, correction) per step

    def bind(self, runner) -> None:
        self.runner = runner
        self.history = O.History(runner.n)

    def reset(self, env: int) -> None:
        self.history.reset([env])

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        r = self.runner
        b = r._buf if r._buf is not None else r.host.gather(r.host.buffers)
        qpos, qvel = b["qpos"], b["qvel"]
        self.history.push({"gravity": O.gravity_in_body(qpos[:, 3:7]) + r.gravity_noise, "base_ang_vel": obs[:, 29:32],
                           "joint_pos": obs[:, 32:61], "joint_vel": obs[:, 61:90],
                           "prev_action": np.clip(obs[:, 0:29], -O.PROPRIO_CLIP, O.PROPRIO_CLIP)})
        mean = self.teacher.act(obs) + self._offset_vec
        rows = r.refs.offset + r.frame
        feedback = O.feedback_features(qpos[:, 0:3], qpos[:, 3:7], qvel[:, 0:3], r.refs.root_pos[rows] + r.ref_offset,
                                       r.refs.root_vel[rows])
        feats = O.actor_observation(self.history.flat(), mean, feedback)
        with self._torch.no_grad():
            corr = self.actor.correction(self._torch.from_numpy(feats)).numpy()
        self.parts.append((mean.copy(), corr))
        return mean + corr
