"""One clip format: the npz convention of BeyondMimic, mjlab and holosoma.

Keys: ``fps``, ``joint_pos``, ``joint_vel``, ``body_pos_w``, ``body_quat_w`` (wxyz),
``body_lin_vel_w``, ``body_ang_vel_w``, ``joint_names``, ``body_names``. holosoma's variant
keeps the root in ``joint_pos`` (N x 36 = root xyz + wxyz quaternion + joints) and
``joint_vel`` (N x 35); both load as they are. Joints are mapped to the teacher's order by
name; the root is the ``pelvis`` body.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from softtrack.errors import InputError
from softtrack.provenance import save_npz
from softtrack.robot import ANCHOR_BODY, JOINT_NAMES, TEACHER_REF_BODY, TRACKED_BODIES

REQUIRED_KEYS = ("fps", "joint_pos", "joint_vel", "body_pos_w", "body_quat_w", "body_lin_vel_w",
                 "body_ang_vel_w", "joint_names", "body_names")
MIN_RATE, MAX_RATE = 0.25, 4.0  # playback rates `retimed` accepts
REQUIRED_BODIES = tuple(dict.fromkeys((ANCHOR_BODY, TEACHER_REF_BODY) + TRACKED_BODIES))


class ClipError(InputError):
    """A motion clip does not satisfy the format; the message names what is wrong."""


@dataclass(frozen=True)
class MotionClip:
    """One reference motion in the BeyondMimic / mjlab / holosoma convention: joint angles and
    velocities in the teacher's order and world-frame body poses and velocities per frame."""
    name: str
    fps: float
    joint_pos: np.ndarray  # (T, 29) teacher order
    joint_vel: np.ndarray  # (T, 29)
    body_names: tuple[str, ...]
    body_pos_w: np.ndarray  # (T, B, 3)
    body_quat_w: np.ndarray  # (T, B, 4) wxyz
    body_lin_vel_w: np.ndarray  # (T, B, 3)
    body_ang_vel_w: np.ndarray  # (T, B, 3)
    source: dict = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return len(self.joint_pos)

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return (self.num_frames - 1) / self.fps

    def body_index(self, name: str) -> int:
        try:
            return self.body_names.index(name)
        except ValueError as e:
            raise ClipError(f"clip {self.name}: no body {name!r}") from e

    def bodies(self, names) -> np.ndarray:
        return np.array([self.body_index(n) for n in names])

    @property
    def root_pos(self) -> np.ndarray:
        return self.body_pos_w[:, self.body_index(ANCHOR_BODY)]

    @property
    def root_quat(self) -> np.ndarray:
        return self.body_quat_w[:, self.body_index(ANCHOR_BODY)]

    def window(self, start_s: float, duration_s: float, name: str | None = None) -> "MotionClip":
        """Frames [start, start + duration] inclusive, so the window lasts exactly duration_s."""
        a = int(round(start_s * self.fps))
        b = a + int(round(duration_s * self.fps))
        if a < 0 or b >= self.num_frames:
            raise ClipError(f"window {start_s}+{duration_s} s is outside clip {self.name} ({self.duration:.2f} s)")
        sl = slice(a, b + 1)
        src = dict(self.source, window={"parent": self.name, "start_s": start_s, "duration_s": duration_s,
                                        "frames": [a, b]})
        return replace(self, name=name or f"{self.name}[{start_s}:{start_s + duration_s}]",
                       joint_pos=self.joint_pos[sl], joint_vel=self.joint_vel[sl],
                       body_pos_w=self.body_pos_w[sl], body_quat_w=self.body_quat_w[sl],
                       body_lin_vel_w=self.body_lin_vel_w[sl], body_ang_vel_w=self.body_ang_vel_w[sl], source=src)

    def retimed(self, rate: float) -> "MotionClip":
        """The same motion played ``rate`` times as fast, resampled at the same fps: frame k is the
        original at time k * rate / fps (linear in positions and angles, scipy's Slerp in body
        orientations), velocities times rate; the clip ends at its last whole step, so it lasts
        duration / rate less at most one frame. A training-side augmentation (the evaluation keeps
        the original timing); rate 1 returns the clip unchanged."""
        if not (np.isfinite(rate) and MIN_RATE <= rate <= MAX_RATE):
            raise ClipError(f"clip {self.name}: playback rate must be in [{MIN_RATE}, {MAX_RATE}], got {rate}")
        if rate == 1.0:
            return self
        from scipy.interpolate import make_interp_spline  # here: scipy.interpolate takes 1.4 s to import
        from scipy.spatial.transform import Rotation, Slerp
        src_t = np.minimum(np.arange(0.0, self.num_frames - 1 + 1e-9, rate), self.num_frames - 1)  # source frame times
        if len(src_t) < 2:
            raise ClipError(f"clip {self.name}: {self.num_frames} frames are too few to play {rate} times as fast")
        frames = np.arange(self.num_frames)

        def lerp(a):
            return make_interp_spline(frames, a, k=1, axis=0)(src_t)

        q = np.stack([Slerp(frames, Rotation.from_quat(self.body_quat_w[:, b], scalar_first=True))(src_t)
                      .as_quat(scalar_first=True) for b in range(len(self.body_names))], axis=1)
        src = dict(self.source, retimed={"parent": self.name, "rate": rate})
        return replace(self, name=f"{self.name}@{rate:g}", joint_pos=lerp(self.joint_pos),
                       joint_vel=rate * lerp(self.joint_vel), body_pos_w=lerp(self.body_pos_w), body_quat_w=q,
                       body_lin_vel_w=rate * lerp(self.body_lin_vel_w),
                       body_ang_vel_w=rate * lerp(self.body_ang_vel_w), source=src)

    def translated(self, dxy: np.ndarray) -> "MotionClip":
        """The same motion moved by dxy in the plane (direction, Z, timing, velocity kept)."""
        off = np.array([dxy[0], dxy[1], 0.0])
        return replace(self, body_pos_w=self.body_pos_w + off)

    def save(self, path: Path) -> None:
        """The clip as npz in the BeyondMimic / holosoma layout, written atomically under a unique temporary
        name (processes that extract the same clip at once each leave a whole file)."""
        save_npz(path, fps=np.array([self.fps]), joint_pos=self.joint_pos, joint_vel=self.joint_vel,
                            body_pos_w=self.body_pos_w, body_quat_w=self.body_quat_w,
                            body_lin_vel_w=self.body_lin_vel_w, body_ang_vel_w=self.body_ang_vel_w,
                            joint_names=np.array(JOINT_NAMES), body_names=np.array(self.body_names))


def validate_clip(clip: MotionClip) -> MotionClip:
    n = clip.name
    T, B = clip.num_frames, len(clip.body_names)
    if not (np.isfinite(clip.fps) and clip.fps > 0):
        raise ClipError(f"clip {n}: fps must be a positive number, got {clip.fps}")
    if T < 2:
        raise ClipError(f"clip {n}: needs at least 2 frames, has {T}")
    shapes = {"joint_pos": (T, 29), "joint_vel": (T, 29), "body_pos_w": (T, B, 3), "body_quat_w": (T, B, 4),
              "body_lin_vel_w": (T, B, 3), "body_ang_vel_w": (T, B, 3)}
    for key, want in shapes.items():
        got = getattr(clip, key).shape
        if got != want:
            raise ClipError(f"clip {n}: {key} has shape {got}, expected {want}")
        arr = getattr(clip, key)
        if not np.all(np.isfinite(arr)):
            frame = int(np.argwhere(~np.isfinite(arr))[0][0])
            raise ClipError(f"clip {n}: {key} contains NaN/inf (first at frame {frame})")
    missing = [b for b in REQUIRED_BODIES if b not in clip.body_names]
    if missing:
        raise ClipError(f"clip {n}: missing tracked bodies {missing}")
    qn = np.linalg.norm(clip.body_quat_w, axis=-1)
    if np.any(np.abs(qn - 1) > 1e-3):
        raise ClipError(f"clip {n}: body_quat_w is not unit-norm (max |q|-1 = {np.abs(qn - 1).max():.3g})")
    return clip


def load_clip(path: Path | str) -> MotionClip:
    """Load and validate an npz clip (BeyondMimic/mjlab or holosoma variant)."""
    path = Path(path)
    name = path.stem
    if not path.is_file():
        raise ClipError(f"clip file not found: {path}")
    try:
        d = np.load(path, allow_pickle=False)
        data = {k: d[k] for k in d.files}
    except Exception as e:  # noqa: BLE001 - any unreadable file is a bad clip
        raise ClipError(f"clip {path}: not a readable npz file ({e})") from e
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise ClipError(f"clip {name}: missing keys {missing} (expected {list(REQUIRED_KEYS)})")
    fps = np.asarray(data["fps"], dtype=float).reshape(-1)
    if fps.size != 1:
        raise ClipError(f"clip {name}: fps must be one number, got shape {np.shape(data['fps'])}")
    jnames = [str(j) for j in data["joint_names"]]
    jp, jv = np.asarray(data["joint_pos"], float), np.asarray(data["joint_vel"], float)
    if jp.ndim != 2 or jv.ndim != 2:
        raise ClipError(f"clip {name}: joint_pos/joint_vel must be 2-D, got {jp.shape} / {jv.shape}")
    J = len(jnames)
    if jp.shape[1] == J + 7 and jv.shape[1] == J + 6:  # holosoma: root inside joint_pos/joint_vel
        jp, jv = jp[:, 7:], jv[:, 6:]
    elif jp.shape[1] != J or jv.shape[1] != J:
        raise ClipError(f"clip {name}: joint_pos has {jp.shape[1]} columns and joint_vel {jv.shape[1]} "
                        f"for {J} joint_names")
    extra = sorted(set(jnames) - set(JOINT_NAMES))
    absent = [j for j in JOINT_NAMES if j not in jnames]
    if absent:
        raise ClipError(f"clip {name}: has {J} joints, the G1 needs 29; missing {absent}"
                        + (f", unknown {extra}" if extra else ""))
    order = [jnames.index(j) for j in JOINT_NAMES]
    clip = MotionClip(
        name=name, fps=float(fps[0]), joint_pos=jp[:, order], joint_vel=jv[:, order],
        body_names=tuple(str(b) for b in data["body_names"]),
        body_pos_w=np.asarray(data["body_pos_w"], float), body_quat_w=np.asarray(data["body_quat_w"], float),
        body_lin_vel_w=np.asarray(data["body_lin_vel_w"], float),
        body_ang_vel_w=np.asarray(data["body_ang_vel_w"], float),
        source={"file": str(path)},
    )
    return validate_clip(clip)
