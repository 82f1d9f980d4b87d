"""Extract the reference embedded in the PPO teacher ONNX into the clip format.

The ONNX returns, for an integer ``time_step``, the reference joint angles and velocities
and the *torso* pose; the step is clamped at the last frame. Root (pelvis) pose follows by
inverting the pelvis->torso forward kinematics at that frame's waist angles; root
velocities by central differences; every body's pose and velocity by MuJoCo forward
kinematics of the G1 model.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from softtrack import assets
from softtrack.motion.clip import MotionClip, load_clip, validate_clip
from softtrack.rotations import angular_velocity_from_quats, quat_apply, quat_apply_inverse, quat_conj, quat_mul
from softtrack.teacher import DEFAULT_TEACHER, teacher_asset

TEACHER_FPS = 50.0
EMBEDDED_NAME = "teacher_dance"


def _same(a: dict, b: dict) -> bool:
    return all(np.array_equal(a[k], b[k]) for k in a)


def embedded_length(teacher) -> int:
    """Number of frames: the first step whose output equals the clamped output far past the end."""
    far = teacher.embedded_reference(10**7)
    lo, hi = 0, 10**7  # invariant: output(hi) == far
    while lo < hi:
        mid = (lo + hi) // 2
        if _same(teacher.embedded_reference(mid), far):
            hi = mid
        else:
            lo = mid + 1
    return lo + 1


def clip_from_teacher(teacher=None) -> MotionClip:
    from softtrack.host.scene import build_model
    from softtrack.teacher import OnnxTeacher

    teacher = teacher or OnnxTeacher()
    T = embedded_length(teacher)
    frames = [teacher.embedded_reference(t) for t in range(T)]
    jp = np.stack([f["joint_pos"] for f in frames]).astype(float)
    jv = np.stack([f["joint_vel"] for f in frames]).astype(float)
    torso_p = np.stack([f["ref_pos_xyz"] for f in frames]).astype(float)
    torso_q = np.stack([f["ref_quat_xyzw"] for f in frames]).astype(float)[:, [3, 0, 1, 2]]
    torso_q /= np.linalg.norm(torso_q, axis=1, keepdims=True)

    model, _ = build_model()
    data = mujoco.MjData(model)
    from softtrack.robot import JOINT_NAMES
    qadr = np.array([model.jnt_qposadr[model.joint(j).id] for j in JOINT_NAMES])
    torso = model.body("torso_link").id
    # pelvis pose from the torso pose
    root_p, root_q = np.zeros((T, 3)), np.zeros((T, 4))
    for t in range(T):
        data.qpos[:] = 0
        data.qpos[3] = 1.0
        data.qpos[qadr] = jp[t]
        mujoco.mj_kinematics(model, data)
        p_pt, q_pt = data.xpos[torso].copy(), data.xquat[torso].copy()
        root_q[t] = quat_mul(torso_q[t], quat_conj(q_pt))
        root_p[t] = torso_p[t] - quat_apply(root_q[t], p_pt)
    return clip_from_root_and_joints(
        EMBEDDED_NAME, TEACHER_FPS, root_p, root_q, jp, jv,
        {"extracted_from": str(teacher.path.name), "teacher_sha256": teacher.sha256, "frames": T,
         "method": "ONNX time_step queries + MuJoCo forward kinematics (pelvis from torso pose)"})


def clip_from_root_and_joints(name: str, fps: float, root_p, root_q, jp, jv, source: dict) -> MotionClip:
    """A validated clip from a pelvis trajectory (positions m, quaternions wxyz) and joint angles and velocities
    (JOINT_NAMES order): root velocities by central differences, every body's pose and velocity by MuJoCo
    forward kinematics of the G1 model."""
    from softtrack.host.scene import build_model
    from softtrack.robot import JOINT_NAMES

    model, _ = build_model()
    data = mujoco.MjData(model)
    qadr = np.array([model.jnt_qposadr[model.joint(j).id] for j in JOINT_NAMES])
    dadr = np.array([model.jnt_dofadr[model.joint(j).id] for j in JOINT_NAMES])
    T = len(jp)
    dt = 1.0 / fps
    root_v = np.gradient(root_p, dt, axis=0)
    root_w = angular_velocity_from_quats(root_q, dt)
    nb = model.nbody - 1
    bp, bq = np.zeros((T, nb, 3)), np.zeros((T, nb, 4))
    bv, bw = np.zeros((T, nb, 3)), np.zeros((T, nb, 3))
    v6 = np.zeros(6)
    for t in range(T):
        data.qpos[0:3], data.qpos[3:7], data.qpos[qadr] = root_p[t], root_q[t], jp[t]
        data.qvel[0:3], data.qvel[3:6] = root_v[t], quat_apply_inverse(root_q[t], root_w[t])
        data.qvel[dadr] = jv[t]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_comVel(model, data)
        bp[t], bq[t] = data.xpos[1:], data.xquat[1:]
        for b in range(1, model.nbody):
            mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_XBODY, b, v6, 0)
            bw[t, b - 1], bv[t, b - 1] = v6[:3], v6[3:]
    names = tuple(model.body(b).name for b in range(1, model.nbody))
    clip = MotionClip(name=name, fps=float(fps), joint_pos=np.asarray(jp, float), joint_vel=np.asarray(jv, float),
                      body_names=names, body_pos_w=bp, body_quat_w=bq, body_lin_vel_w=bv, body_ang_vel_w=bw,
                      source=source)
    return validate_clip(clip)


def embedded_name(teacher: str = DEFAULT_TEACHER) -> str:
    """The embedded reference's clip name: ``teacher_dance`` for the default teacher (as before
    teachers were selectable), ``<teacher>_dance`` for another registered one."""
    return EMBEDDED_NAME if teacher == DEFAULT_TEACHER else f"{teacher}_dance"


def embedded_clip_path(root: Path | None = None, teacher: str = DEFAULT_TEACHER) -> Path:
    sha = assets.asset_sha256(teacher_asset(teacher))
    return (root or assets.cache_root()) / "derived" / f"{embedded_name(teacher)}_{sha[:12]}.npz"


def load_embedded_clip(rebuild: bool = False, teacher: str = DEFAULT_TEACHER) -> MotionClip:
    """A registered teacher's embedded reference (the default's: the 131.5 s dance), extracted once
    into the cache (derived from pinned files)."""
    from softtrack.teacher import OnnxTeacher

    path = embedded_clip_path(teacher=teacher)
    if rebuild or not path.is_file():
        clip = clip_from_teacher(OnnxTeacher(teacher_asset(teacher)))
        clip.save(path)  # atomic: concurrent first uses (test workers, subprocesses) each write a whole file
    clip = load_clip(path)
    return MotionClip(**{**clip.__dict__, "name": embedded_name(teacher),
                         "source": {"file": str(path), "teacher": teacher,
                                    "teacher_sha256": assets.asset_sha256(teacher_asset(teacher))}})
