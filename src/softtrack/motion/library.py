"""Named windows over the teacher's reference, phase sampling and future frames.

The report's development clips move at 0.8-1.3 m/s; the teacher's dance is slower (0.37 m/s
on average), so the three development windows (5, 8 and 6 s, as the report's) are the
highest-mean-planar-pelvis-speed windows of those lengths, chosen greedily without overlap.
Reserved windows are the next such triple, disjoint from the development ones; the training
pool is what remains, with a guard gap, cut into pieces. ``data/windows.json`` holds the
result with its provenance; a test recomputes it from the clip.
"""

from __future__ import annotations

import json
import math
from importlib import resources
from pathlib import Path

import numpy as np

from softtrack.motion.clip import ClipError, MotionClip, load_clip
from softtrack.teacher import DEFAULT_TEACHER, known_teacher

WINDOWS_FILE = "windows.json"
DEV_DURATIONS_S = (5.0, 8.0, 6.0)
WINDOW_GRID_S = 0.5
GUARD_S = 1.0
TRAIN_PIECE_MAX_S = 12.0
TRAIN_PIECE_MIN_S = 4.0
FUTURE_FRAMES = 10
FUTURE_SPACING_S = 0.1
PHASE_TAIL_S = 2.0
WINDOW_SETS = ("dev", "train", "reserved")


def mean_planar_speed(clip: MotionClip, start_s: float, duration_s: float) -> float:
    a = int(round(start_s * clip.fps))
    b = a + int(round(duration_s * clip.fps))
    v = clip.body_lin_vel_w[a:b + 1, clip.body_index("pelvis"), :2]
    return float(np.linalg.norm(v, axis=-1).mean())


def _overlaps(a0, a1, spans, guard=0.0) -> bool:
    return any(a0 < b1 + guard and b0 < a1 + guard for b0, b1 in spans)


def _greedy(clip: MotionClip, durations, taken: list) -> list[dict]:
    out = []
    for dur in durations:
        starts = np.arange(0.0, clip.duration - dur + 1e-9, WINDOW_GRID_S)
        speeds = np.array([mean_planar_speed(clip, s, dur) for s in starts])
        for k in np.argsort(-speeds, kind="stable"):
            s = float(starts[k])
            if not _overlaps(s, s + dur, taken, GUARD_S):
                taken.append((s, s + dur))
                out.append({"start_s": s, "duration_s": dur, "mean_planar_speed_mps": round(float(speeds[k]), 4)})
                break
        else:
            raise ClipError(f"no free {dur} s window left in {clip.name}")
    return out


def choose_windows(clip: MotionClip) -> dict:
    taken: list = []
    dev = _greedy(clip, DEV_DURATIONS_S, taken)
    reserved = _greedy(clip, DEV_DURATIONS_S, taken)
    for k, w in enumerate(dev):
        w["name"] = f"dev{k}_{int(w['duration_s'])}s"
    for k, w in enumerate(reserved):
        w["name"] = f"reserved{k}_{int(w['duration_s'])}s"
    free, cursor = [], 0.0
    for s0, s1 in sorted(taken):
        if s0 - GUARD_S > cursor:
            free.append((cursor, s0 - GUARD_S))
        cursor = max(cursor, s1 + GUARD_S)
    if cursor < clip.duration:
        free.append((cursor, clip.duration))
    train = []
    for s0, s1 in free:
        length = s1 - s0
        if length < TRAIN_PIECE_MIN_S:
            continue
        pieces = math.ceil(length / TRAIN_PIECE_MAX_S)
        step = math.floor(length / pieces / 0.02) * 0.02  # whole frames
        for p in range(pieces):
            a = round(s0 + p * step, 2)
            train.append({"name": f"train{len(train):02d}", "start_s": a, "duration_s": round(step, 2),
                          "mean_planar_speed_mps": round(mean_planar_speed(clip, a, step), 4)})
    return {"dev": dev, "reserved": reserved, "train": train}


SET_FRACTION = 0.2
"""A motion set's dev and reserved sets each take this share of its motions (at least one each)."""


def motion_set_split(motions: list[dict]) -> dict:
    """dev / reserved / train over a set of whole motions (``disk_clips`` entries), by the windows' rule:
    dev = the fastest (mean planar pelvis speed), reserved = the next as many, train = the rest."""
    usable = sorted((m for m in motions if "error" not in m), key=lambda m: (-m["mean_planar_speed_mps"], m["path"]))
    if len(usable) < 3:
        raise ClipError(f"a split needs at least 3 usable motions (one per set), {len(usable)} found")
    k = max(1, round(SET_FRACTION * len(usable)))
    return {"dev": usable[:k], "reserved": usable[k:2 * k], "train": usable[2 * k:]}


def motion_hash(path: Path) -> str:
    """SHA256 of an npz clip, or of a motion folder's CSV files and metadata (names and contents, in order)."""
    import hashlib

    from softtrack.hashing import sha256_file

    path = Path(path)
    if path.is_file():
        return sha256_file(path)
    h = hashlib.sha256()
    for f in sorted(p for p in path.iterdir() if p.is_file() and p.suffix in (".csv", ".txt")):
        h.update(f.name.encode() + b"\0" + bytes.fromhex(sha256_file(f)))
    return h.hexdigest()


def split_document(paths, motions: list[dict]) -> dict:
    sets = motion_set_split(motions)
    return {"about": "dev / reserved / train over a set of motions (softtrack clips --paths ... --write-split); "
                     "load a set with --clips FILE:dev (each motion checked against its SHA256)",
            "source": [str(p) for p in paths],
            "rule": f"dev = the fastest {SET_FRACTION:.0%} of the usable motions by mean planar pelvis speed (at least "
                    "one), reserved = the next as many, train = the rest (the windows' rule over whole motions)",
            **{k: [{"name": m["name"], "path": str(Path(m["path"]).resolve()), "format": m["format"],
                    "sha256": motion_hash(Path(m["path"])), "duration_s": m["duration_s"],
                    "mean_planar_speed_mps": m["mean_planar_speed_mps"]} for m in v] for k, v in sets.items()}}


def split_set(path: Path, set_name: str) -> list[MotionClip]:
    """The clips of one set of a split file, each checked against its recorded SHA256."""
    from softtrack.motion.sonic_motion import load_sonic_motion

    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise ClipError(f"--clips {path}:{set_name}: not a readable split file ({e})") from e
    if set_name not in WINDOW_SETS or set_name not in doc:
        raise ClipError(f"--clips {path}:{set_name}: a split file has the sets {', '.join(WINDOW_SETS)}")
    clips = []
    for m in doc[set_name]:
        if motion_hash(Path(m["path"])) != m["sha256"]:
            raise ClipError(f"--clips {path}:{set_name}: {m['path']} changed since the split was written")
        clips.append(load_sonic_motion(Path(m["path"])) if m["format"] == "sonic" else load_clip(m["path"]))
    return clips


def windows_document(clip: MotionClip, teacher: str = DEFAULT_TEACHER) -> dict:
    return {
        "about": f"Named windows over the reference embedded in the teacher {teacher}; regenerate with "
                 f"`softtrack clips --teacher {teacher} --write-windows` (a test checks this file against the rule).",
        "source": {"clip": clip.name, "teacher": teacher, "teacher_sha256": clip.source.get("teacher_sha256"),
                   "frames": clip.num_frames, "fps": clip.fps, "duration_s": clip.duration},
        "rule": {"dev_durations_s": list(DEV_DURATIONS_S), "grid_s": WINDOW_GRID_S, "guard_s": GUARD_S,
                 "selection": "greedy highest mean planar pelvis speed, no overlap (guard gap); reserved = "
                              "next triple; train = the rest cut into pieces of at most "
                              f"{TRAIN_PIECE_MAX_S} s (pieces under {TRAIN_PIECE_MIN_S} s dropped)"},
        **choose_windows(clip),
    }


def windows_file(teacher: str = DEFAULT_TEACHER) -> str:
    """The data file of a registered teacher's clip sets (data/teachers.json names it)."""
    entry = known_teacher(teacher)
    if entry is None:
        raise ClipError(f"teacher {teacher!r} has no clip sets (it is not registered in data/teachers.json): "
                        "give --clips as npz files")
    return entry["windows"]


def load_windows_document(teacher: str = DEFAULT_TEACHER) -> dict:
    return json.loads(resources.files("softtrack").joinpath("data", windows_file(teacher)).read_text())


def window_set(name: str, clip: MotionClip | None = None, teacher: str = DEFAULT_TEACHER) -> list[MotionClip]:
    """The clips of a named window set (`dev`, `train`, `reserved`) of a registered teacher."""
    if name not in WINDOW_SETS:
        raise ClipError(f"unknown window set {name!r}; choose one of {list(WINDOW_SETS)} or give npz paths")
    from softtrack.motion.extract import load_embedded_clip

    doc = load_windows_document(teacher)
    clip = clip or load_embedded_clip(teacher=teacher)
    if doc["source"]["teacher_sha256"] != clip.source.get("teacher_sha256"):
        raise ClipError(f"{windows_file(teacher)} was made from a different teacher file; regenerate it")
    return [clip.window(w["start_s"], w["duration_s"], name=w["name"]) for w in doc[name]]


def _playback_rate(item: str) -> tuple[str, float]:
    """``SPEC@RATE`` -> (SPEC, RATE); without a suffix the rate is 1 (the original timing)."""
    base, at, tail = item.rpartition("@")
    if not at or Path(item).exists():  # a file whose name holds an @ is a file
        return item, 1.0
    try:
        rate = float(tail)
    except ValueError:
        raise ClipError(f"--clips {item!r} is no file, and after @ comes a playback rate, a number (e.g. "
                        "train@1.5)") from None
    return base, rate


def resolve_clips(spec: tuple[str, ...], teacher: str = DEFAULT_TEACHER) -> list[MotionClip]:
    """Clips from window-set names (dev, train, reserved) of the teacher's clip sets, single windows
    as SET:NAME (e.g. dev:dev1_8s) and npz paths, in order; names must be unique. A suffix @RATE
    (e.g. train@1.5) plays those clips RATE times as fast (`MotionClip.retimed`), for training."""
    if not spec:
        raise ClipError("no clips given; use --clips dev|train|reserved, SET:WINDOW or npz paths")
    clips: list[MotionClip] = []
    for item in spec:
        s, rate = _playback_rate(item)
        first = len(clips)
        if s in WINDOW_SETS:
            clips.extend(window_set(s, teacher=teacher))
        elif s.partition(":")[1] and s.partition(":")[0] in WINDOW_SETS:
            set_name, _, window = s.partition(":")
            windows = window_set(set_name, teacher=teacher)
            found = [c for c in windows if c.name == window]
            if not found:
                raise ClipError(f"--clips {s!r}: the {set_name} set has no window {window!r}; "
                                f"it has {', '.join(c.name for c in windows)}")
            clips.extend(found)
        elif s.rpartition(":")[0].endswith(".json") and Path(s.rpartition(":")[0]).is_file():  # a split's set
            clips.extend(split_set(Path(s.rpartition(":")[0]), s.rpartition(":")[2]))
        elif Path(s).is_dir():  # GEAR-SONIC's motion format: one folder, or a folder of motion folders
            from softtrack.motion.sonic_motion import load_sonic_motion, sonic_motion_dirs

            dirs = sonic_motion_dirs(Path(s))
            if not dirs:
                raise ClipError(f"--clips {s!r}: a folder, but neither a GEAR-SONIC motion (joint_pos.csv, "
                                "joint_vel.csv, body_pos.csv, body_quat.csv) nor a folder of them")
            clips.extend(load_sonic_motion(d) for d in dirs)
        elif s.endswith(".npz") or Path(s).exists():
            clips.append(load_clip(s))
        else:
            raise ClipError(f"--clips {s!r} is neither a window set ({', '.join(WINDOW_SETS)}), a SET:WINDOW, "
                            "an npz file nor a GEAR-SONIC motion folder")
        clips[first:] = [c.retimed(rate) for c in clips[first:]]
    names = [c.name for c in clips]
    if len(set(names)) != len(names):
        raise ClipError(f"clip names must be unique, got {names}")
    return clips


def sample_start_frame(rng: np.random.Generator, length_s: float, fps: float) -> int:
    """Report section 6: floor(U[0,1] * max(length - 2, 0) * fps); short clips start at zero."""
    return int(math.floor(rng.uniform() * max(length_s - PHASE_TAIL_S, 0.0) * fps))


def future_frames(frame, fps: float, last_frame, n: int = FUTURE_FRAMES, spacing_s: float = FUTURE_SPACING_S):
    """Indices of n reference frames 0.1 s apart after ``frame`` (k = 1..n), held at the clip end."""
    k = np.arange(1, n + 1)
    idx = np.asarray(frame)[..., None] + np.round(k * spacing_s * fps).astype(int)
    return np.minimum(idx, np.asarray(last_frame)[..., None])
