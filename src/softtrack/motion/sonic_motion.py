"""Motions in GEAR-SONIC's format, as its deployment reference reads them (docs/teachers.md).

One folder per motion, CSV files with one header line, one row per 50 Hz control tick
(GR00T-WholeBodyControl, gear_sonic_deploy/.../motion_data_reader.hpp, docs motion_reference.md):

- ``joint_pos.csv`` (T, 29) rad and ``joint_vel.csv`` (T, 29) rad/s, joints in IsaacLab order;
- ``body_pos.csv`` (T, 3 B) m and ``body_quat.csv`` (T, 4 B) wxyz, world frame, body 0 the pelvis;
- ``metadata.txt``: a line ``Body part indexes:`` with the IsaacLab body index of each body group (the
  first must be 0, the pelvis). ``body_lin_vel.csv``, ``body_ang_vel.csv`` and the SMPL files are not read.

The clip keeps the pelvis trajectory and the joints; every other body's pose and velocity comes from MuJoCo
forward kinematics of our G1 (as for the embedded dance), so the clip has every body the environment tracks
whatever bodies the file lists. A folder whose subfolders are such motions (the reference's own layout) gives
one clip per subfolder, in name order.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from softtrack.motion.clip import ClipError, MotionClip
from softtrack.robot import ISAACLAB_OF_MUJOCO

SONIC_FPS = 50.0
REQUIRED_FILES = ("joint_pos.csv", "joint_vel.csv", "body_pos.csv", "body_quat.csv")


def is_sonic_motion(path: Path) -> bool:
    return Path(path).is_dir() and all((Path(path) / f).is_file() for f in REQUIRED_FILES)


def sonic_motion_dirs(path: Path) -> list[Path]:
    """The motion folders at PATH: PATH itself, or its subfolders that are motions (name order)."""
    path = Path(path)
    if is_sonic_motion(path):
        return [path]
    return sorted(p for p in path.iterdir() if is_sonic_motion(p)) if path.is_dir() else []


def _csv(path: Path, width: int | None, name: str) -> np.ndarray:
    try:
        a = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError) as e:
        raise ClipError(f"motion {name}: {path.name} is not a CSV of numbers with one header line ({e})") from e
    if width is not None and a.shape[1] != width:
        raise ClipError(f"motion {name}: {path.name} has {a.shape[1]} columns, need {width}")
    if not np.isfinite(a).all():
        raise ClipError(f"motion {name}: {path.name} holds non-finite values")
    return a


def body_indexes(path: Path, name: str) -> list[int] | None:
    """The ``Body part indexes:`` list of metadata.txt (None without the file)."""
    if not path.is_file():
        return None
    m = re.search(r"Body part indexes:\s*\[([^\]]*)\]", path.read_text())
    if m is None:
        raise ClipError(f"motion {name}: metadata.txt has no `Body part indexes: [...]` line")
    return [int(x) for x in m.group(1).replace(",", " ").split()]


def load_sonic_motion(path: Path) -> MotionClip:
    """One motion folder as a validated clip (see the module docstring)."""
    from softtrack.motion.extract import clip_from_root_and_joints

    path = Path(path)
    name = path.name
    missing = [f for f in REQUIRED_FILES if not (path / f).is_file()]
    if missing:
        raise ClipError(f"motion {name}: missing {', '.join(missing)} (a SONIC motion folder holds "
                        f"{', '.join(REQUIRED_FILES)})")
    jp, jv = (_csv(path / f, 29, name) for f in ("joint_pos.csv", "joint_vel.csv"))
    bq = _csv(path / "body_quat.csv", None, name)
    bp = _csv(path / "body_pos.csv", None, name)
    if bq.shape[1] % 4 or bp.shape[1] % 3 or bq.shape[1] // 4 != bp.shape[1] // 3:
        raise ClipError(f"motion {name}: body_quat.csv ({bq.shape[1]} columns) and body_pos.csv ({bp.shape[1]}) "
                        "do not hold 4 and 3 columns for the same bodies")
    lengths = {len(jp), len(jv), len(bq), len(bp)}
    if len(lengths) != 1:
        raise ClipError(f"motion {name}: the files have different frame counts {sorted(lengths)}")
    idx = body_indexes(path / "metadata.txt", name)
    if idx is not None and (len(idx) != bq.shape[1] // 4 or idx[0] != 0):
        raise ClipError(f"motion {name}: metadata.txt's body indexes {idx[:4]}... must list every body group, "
                        "the pelvis (IsaacLab body 0) first")
    root_q = bq[:, :4] / np.linalg.norm(bq[:, :4], axis=1, keepdims=True)
    ours = list(ISAACLAB_OF_MUJOCO)  # our joint m is IsaacLab column ISAACLAB_OF_MUJOCO[m]
    return clip_from_root_and_joints(name, SONIC_FPS, bp[:, :3], root_q, jp[:, ours], jv[:, ours],
                                     {"sonic_motion": str(path), "frames": len(jp),
                                      "method": "GEAR-SONIC CSV motion (pelvis + IsaacLab joints) + MuJoCo forward "
                                                "kinematics"})
