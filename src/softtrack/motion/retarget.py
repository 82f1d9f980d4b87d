"""G1 motions retargeted from human motion: a retargeter's generalized coordinates as a clip.

holosoma-retargeting (PyPI, Apache-2.0; scripts/retarget_holosoma.py runs it in its own venv) writes, per
motion, ``qpos`` (T, 36): the pelvis position (m) and orientation (wxyz), then the 29 joint angles in the G1
MJCF's order (= robot.JOINT_NAMES), at its ``fps`` (30 for its demo motions). This module resamples that to
the 50 Hz control rate (positions and angles linearly, the pelvis orientation by spherical interpolation,
scipy's Slerp), takes joint velocities as central differences of the resampled angles and builds the clip by
MuJoCo forward kinematics of our G1 (``extract.clip_from_root_and_joints``), so every body and velocity is
computed here, not read from a converter.
"""

from __future__ import annotations

import numpy as np

from softtrack.motion.clip import ClipError, MotionClip

CONTROL_FPS = 50.0


def clip_from_qpos(name: str, qpos: np.ndarray, fps: float, source: dict, target_fps: float = CONTROL_FPS
                   ) -> MotionClip:
    from scipy.interpolate import make_interp_spline
    from scipy.spatial.transform import Rotation, Slerp

    from softtrack.motion.extract import clip_from_root_and_joints

    q = np.asarray(qpos, float)
    if q.ndim != 2 or q.shape[1] != 36:
        raise ClipError(f"motion {name}: qpos has shape {q.shape}, need (T, 36): pelvis xyz, wxyz, 29 joints")
    if not (np.isfinite(fps) and fps > 0) or len(q) < 2 or not np.isfinite(q).all():
        raise ClipError(f"motion {name}: needs a positive fps, two or more frames and finite values")
    t_src = np.arange(len(q)) / fps
    t = np.minimum(np.arange(0.0, t_src[-1] + 1e-9, 1.0 / target_fps), t_src[-1])
    lin = make_interp_spline(t_src, np.concatenate([q[:, :3], q[:, 7:]], axis=1), k=1, axis=0)(t)
    quat = q[:, 3:7] / np.linalg.norm(q[:, 3:7], axis=1, keepdims=True)
    root_q = Slerp(t_src, Rotation.from_quat(quat, scalar_first=True))(t).as_quat(scalar_first=True)
    root_q *= np.sign(root_q[:, :1] + 1e-12)  # w >= 0: one hemisphere, as MuJoCo's xquat
    jp = lin[:, 3:]
    jv = np.gradient(jp, 1.0 / target_fps, axis=0)
    return clip_from_root_and_joints(name, target_fps, lin[:, :3], root_q, jp, jv,
                                     {**source, "resampled": {"from_fps": float(fps), "to_fps": target_fps}})
