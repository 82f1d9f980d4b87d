"""Evaluation policies: mean actions from what a policy may see at a control step.

A policy is a callable ``policy(inp: PolicyInput) -> (N, 29) actions``; it is handed observations,
never the loop that steps the environments. One with per-environment state (the residual's history)
also has ``start(n_envs)`` and ``reset(env)``, which the loop calls.

- ``TeacherPolicy``: the frozen teacher's mean action on its input (the 154 values, or GEAR-SONIC's).
- ``NoisyPolicy``: any of these with training's exploration noise added (a diagnostic: what the
  stochastic policy that PPO collects with costs against its own mean).
- ``ResidualPolicy``: a checkpoint from `softtrack train` (the frozen ONNX teacher + the bounded
  residual, mean actions). It sees exactly what ``--policy teacher`` sees (the teacher's 154 values,
  corrupted as in training unless --no-obs-noise, the same ONNX session) and builds the actor's 967
  values with the same functions as training (env.observations): history, teacher mean, kinematic
  feedback.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from softtrack.env import observations as O
from softtrack.teacher import OBS_SLICES as S

REFERENCE_AHEAD_FRAMES = (5, 12, 25)  # 0.1, 0.24 and 0.5 s at the 50 Hz control rate


class PolicyInput:
    """Everything an evaluation policy may use at one control step, all environments at once.

    ``teacher``: (N, 154) float32, the teacher's observation (layout softtrack.teacher.OBS_SLICES),
    corrupted as in training; ``teacher_input``: the teacher's own input as its view built it from those
    (softtrack.teacher.CanonicalView: the same array for every ONNX teacher). ``gravity_noise``: (N, 3), this
    step's projected-gravity corruption
    (zero without observation noise). ``qpos`` (N, nq) and ``qvel`` (N, nv): the robot's generalized
    state (free joint first: pelvis position m and quaternion wxyz; world linear m/s and
    pelvis-frame angular rad/s). ``ref_anchor_pos`` (N, 3) m and ``ref_anchor_vel`` (N, 3) m/s: the
    reference pelvis at this frame (placement offset included), computed only when read.
    """

    __slots__ = ("teacher", "teacher_input", "gravity_noise", "qpos", "qvel", "_refs", "_rows", "_offset")

    def __init__(self, teacher, gravity_noise, qpos, qvel, refs, rows, ref_offset, teacher_input=None):
        self.teacher, self.gravity_noise, self.qpos, self.qvel = teacher, gravity_noise, qpos, qvel
        self.teacher_input = teacher if teacher_input is None else teacher_input
        self._refs, self._rows, self._offset = refs, rows, ref_offset

    @property
    def rows(self) -> np.ndarray:
        """(N,) each environment's row of the reference tables at this frame."""
        return self._rows

    @property
    def last_rows(self) -> np.ndarray:
        """(N,) the row of each environment's clip's last frame."""
        return self._refs.offset + self._refs.last

    @property
    def refs(self):
        """The reference tables (env.reference.ReferenceBank): command (joint angles, velocities), root_quat..."""
        return self._refs

    @property
    def ref_anchor_pos(self) -> np.ndarray:
        return self._refs.root_pos[self._rows] + self._offset

    @property
    def ref_anchor_vel(self) -> np.ndarray:
        return self._refs.root_vel[self._rows]

    def reference_ahead(self, frames=REFERENCE_AHEAD_FRAMES) -> np.ndarray:
        """The reference's next frames, (N, 35 * len(frames)), computed only when asked (no policy reads
        it; distillation records it as a candidate input): per frame ahead (clamped at the clip's last),
        the reference pelvis position relative to the robot's pelvis and its velocity, both in the robot's
        heading frame, then the reference joint angles (29)."""
        refs, rows, qpos = self._refs, self._rows, self.qpos
        yaw = O.yaw_of(qpos[:, 3:7])
        parts = []
        for k in frames:
            r = np.minimum(rows + int(k), refs.offset + refs.last)
            parts += [O.heading_rotate_inverse(yaw, refs.root_pos[r] + self._offset - qpos[:, 0:3]),
                      O.heading_rotate_inverse(yaw, refs.root_vel[r]), refs.command[r, :29]]
        return np.concatenate(parts, axis=1)


def observe_teacher(view, inp: PolicyInput) -> np.ndarray:
    """The teacher's own input at this step from what ``inp`` holds (a stateful view, GEAR-SONIC's, pushes the step
    into its histories): the canonical values, the pelvis orientation, the gravity direction as observed (with
    this step's corruption) and the reference rows."""
    if view.canonical_only:
        return inp.teacher
    q = inp.qpos[:, 3:7]
    return view.observe(inp.teacher, q, O.gravity_in_body(q) + inp.gravity_noise, inp.refs, inp.rows, inp.last_rows)


class TeacherPolicy:
    """Mean action of the frozen teacher (a policy.teachers.Teacher, its ONNX session behind its adapter, or
    policy.sonic.SonicTeacher) on the input its view built, in our joint order."""

    def __init__(self, teacher, record: bool = False):
        self.teacher = teacher
        self.parts = [] if record else None  # (teacher mean, zero correction) per step, for action accounting

    def snapshot(self) -> dict:
        return {"parts": None if self.parts is None else list(self.parts)}

    def restore(self, snap: dict) -> None:
        if self.parts is not None:
            self.parts[:] = snap["parts"]

    def __call__(self, inp: PolicyInput) -> np.ndarray:
        a = self.teacher.act(inp.teacher_input)
        if self.parts is not None:
            self.parts.append((a.copy(), np.zeros_like(a)))
        return a


class ResidualPolicy:
    """A `softtrack train` checkpoint as mean actions: the teacher's mean (with the checkpoint's ankle
    handicap, if any) plus the bounded residual's correction; refuses a checkpoint trained over
    another teacher."""

    def __init__(self, checkpoint: Path, teacher, device: str = "cpu"):
        """``teacher``: a policy.teachers.Teacher (the adapter over the frozen file); ``device``: where the
        residual runs (the teacher's mean always comes from its ONNX session on the CPU)."""
        from softtrack.hashing import sha256_file
        from softtrack.policy.checkpoint import build_actor, load_checkpoint
        from softtrack.teacher import TeacherIntegrityError

        ck = load_checkpoint(checkpoint)
        if ck["teacher_sha256"] != teacher.sha256:
            raise TeacherIntegrityError(f"{checkpoint} was trained over teacher {ck['teacher_sha256'][:12]}, "
                                        f"not --teacher {teacher.name} ({teacher.sha256[:12]})")
        offset = float(ck.get("teacher_ankle_offset", 0.0))
        actor = build_actor(teacher.torch_module(), offset)
        actor.load_residual(ck["residual"])
        self._setup(actor, teacher, offset, device)
        self.info = {"policy": "residual", "checkpoint": str(checkpoint), "checkpoint_sha256": sha256_file(checkpoint),
                     "rollout": ck["rollout"], **teacher.info(), "teacher_ankle_offset": self.offset,
                     "torch_threads": 1, "residual_device": str(self.device)}

    @classmethod
    def with_actor(cls, actor, teacher, info: dict, device: str = "cpu") -> "ResidualPolicy":
        """A residual held in memory (distillation's student between its fits), not read from a file."""
        self = cls.__new__(cls)
        self._setup(actor, teacher, 0.0, device)
        self.info = {"policy": "residual", **teacher.info(), **info, "torch_threads": 1,
                     "residual_device": str(self.device)}
        return self

    def _setup(self, actor, teacher, offset: float, device: str) -> None:
        import torch

        from softtrack.policy.checkpoint import ankle_pitch_offset

        self.teacher, self.offset, self.actor = teacher, offset, actor
        self.actor.eval()
        self.device = torch.device(device)
        self.actor.to(self.device)
        # one PyTorch thread: float32 sums depend on the thread count, and an evaluation must give the
        # same evaluation.json whatever the process ran before (training sets its own count)
        torch.set_num_threads(1)
        self._torch = torch
        self._offset_vec = ankle_pitch_offset(self.offset)
        self.history = None
        self.parts: list[tuple[np.ndarray, np.ndarray]] = []  # (teacher mean, correction) per step

    def start(self, n_envs: int) -> None:
        self.history = O.History(n_envs)

    def reset(self, env: int) -> None:
        self.history.reset([env])

    def snapshot(self) -> dict:
        return {"parts": list(self.parts), "history": self.history.state()}

    def restore(self, snap: dict) -> None:
        self.parts[:] = snap["parts"]
        self.history.load_state(snap["history"])

    def inputs(self, inp: PolicyInput) -> tuple[np.ndarray, np.ndarray]:
        """(the actor's 967 values, the teacher's mean) for this step; pushes this step into the history."""
        obs, qpos, qvel = inp.teacher, inp.qpos, inp.qvel
        self.history.push({"gravity": O.gravity_in_body(qpos[:, 3:7]) + inp.gravity_noise,
                           "base_ang_vel": obs[:, S["base_ang_vel"]], "joint_pos": obs[:, S["dof_pos"]],
                           "joint_vel": obs[:, S["dof_vel"]],
                           "prev_action": np.clip(obs[:, S["actions"]], -O.PROPRIO_CLIP, O.PROPRIO_CLIP)})
        mean = self.teacher.act(inp.teacher_input) + self._offset_vec
        feedback = O.feedback_features(qpos[:, 0:3], qpos[:, 3:7], qvel[:, 0:3], inp.ref_anchor_pos, inp.ref_anchor_vel)
        return O.actor_observation(self.history.flat(), mean, feedback), mean

    def correction(self, feats: np.ndarray) -> np.ndarray:
        """The residual's correction, one environment at a time: PyTorch's float32 sums depend on the batch's
        size (measured: 2e-8 between 12 rows and 3), so a batch would let what runs beside an environment
        change its episodes."""
        torch = self._torch
        with torch.no_grad():
            x = torch.from_numpy(feats).to(self.device)
            return torch.cat([self.actor.correction(x[i:i + 1]) for i in range(len(feats))]).cpu().numpy()

    def __call__(self, inp: PolicyInput) -> np.ndarray:
        feats, mean = self.inputs(inp)
        corr = self.correction(feats)
        self.parts.append((mean.copy(), corr))
        return mean + corr


class NoisyPolicy:
    """A policy's mean plus independent Gaussian noise of ``std`` on each of the 29 normalized
    actions, as training samples them (rl.config.ACTION_STD = 0.10), from its own seeded generator.
    The recorded (teacher, correction) parts stay the wrapped policy's means."""

    def __init__(self, policy, std: float, seed: int):
        self.policy, self.std = policy, float(std)
        self.rng = np.random.default_rng([seed, 0x6E6F697365])  # its own stream, apart from the observation noise
        self.parts = getattr(policy, "parts", None)
        if hasattr(policy, "start"):
            self.start, self.reset = policy.start, policy.reset

    def snapshot(self) -> dict:
        return {"policy": self.policy.snapshot(), "rng": self.rng.bit_generator.state}

    def restore(self, snap: dict) -> None:
        self.policy.restore(snap["policy"])
        self.rng.bit_generator.state = snap["rng"]

    def __call__(self, inp: PolicyInput) -> np.ndarray:
        a = self.policy(inp)
        return a + self.std * self.rng.standard_normal(a.shape)
