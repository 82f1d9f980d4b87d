"""`softtrack clips`: every clip softtrack can use, with source, length, speed and the teacher it suits.

Each registered teacher (data/teachers.json) brings its embedded motion and its clip sets (dev,
reserved, train windows over that motion, in the windows file the registry names). The wheels also
carry motion clips in the npz convention, which load with ``--clips PATH``; no registered teacher
was trained on them, and ``WHEEL_CLIPS`` says so with what was measured.
"""

from __future__ import annotations

from pathlib import Path

from softtrack import assets
from softtrack.motion.clip import ClipError, load_clip
from softtrack.motion.library import (
    WINDOW_SETS,
    load_windows_document,
    mean_planar_speed,
    windows_document,
    windows_file,
)
from softtrack.teacher import known_teacher, teacher_registry

WHEEL_CLIPS = {
    "CLIP_LARGEBOX": "no registered teacher: both were trained on one dance (the holosoma PPO teacher fell 8 times "
                     "in 10 s on it, measured on rigid ground)",
    "CLIP_CRAWL_SLOPE": "no registered teacher: a crawl on a slope, outside both teachers' dance",
}


def teacher_clip_sets(name: str) -> dict:
    """One registered teacher's embedded motion and its three clip sets."""
    from softtrack.motion.extract import load_embedded_clip

    entry = known_teacher(name)
    clip = load_embedded_clip(teacher=name)
    doc = load_windows_document(name)
    return {"teacher": name, "about": entry["about"], "windows_file": windows_file(name),
            "motion": {"name": clip.name, "frames": clip.num_frames, "duration_s": round(clip.duration, 3),
                       "mean_planar_speed_mps": round(mean_planar_speed(clip, 0.0, clip.duration - 1.0 / clip.fps), 4),
                       "teacher_sha256": clip.source.get("teacher_sha256")},
            **{s: doc[s] for s in WINDOW_SETS}}


def _summary(c, path: Path, fmt: str) -> dict:
    return {"name": c.name, "path": str(path), "format": fmt, "frames": c.num_frames, "fps": c.fps,
            "duration_s": round(c.duration, 3),
            "mean_planar_speed_mps": round(mean_planar_speed(c, 0.0, c.duration - 1.0 / c.fps), 4)}


def disk_clips(paths) -> list[dict]:
    """Every motion under PATHS (npz clips and GEAR-SONIC motion folders, searched recursively), each loaded
    with the validation --clips applies: its summary, or what is wrong with it (``error``)."""
    from softtrack.motion.sonic_motion import is_sonic_motion, load_sonic_motion

    found: list[tuple[Path, str]] = []
    for p in map(Path, paths):
        if not p.exists():
            raise ClipError(f"--paths {p}: no such file or folder")
        if p.is_file():
            found.append((p, "npz"))
            continue
        for d in sorted([p, *p.rglob("*")]):
            if d.is_dir() and is_sonic_motion(d):
                found.append((d, "sonic"))
            elif d.is_file() and d.suffix == ".npz":
                found.append((d, "npz"))
    out = []
    for path, fmt in found:
        try:
            out.append(_summary(load_sonic_motion(path) if fmt == "sonic" else load_clip(path), path, fmt))
        except ClipError as e:
            out.append({"name": path.stem, "path": str(path), "format": fmt, "error": str(e)})
    return out


def clip_listing(teacher: str | None = None, paths=()) -> dict:
    known = list(teacher_registry()["teachers"])
    if teacher is not None and teacher not in known:
        raise ClipError(f"--teacher {teacher!r}: clip sets exist for the registered teachers only ({', '.join(known)})")
    names = [teacher] if teacher else known
    wheel = []
    for key, suits in WHEEL_CLIPS.items():
        asset = getattr(assets, key)
        path = assets.asset_path(asset)
        c = load_clip(path)
        wheel.append({"name": c.name, "path": str(path), "source": f"{asset[0]}: {asset[1]}", "frames": c.num_frames,
                      "duration_s": round(c.duration, 3),
                      "mean_planar_speed_mps": round(mean_planar_speed(c, 0.0, c.duration - 1.0 / c.fps), 4),
                      "suits": suits})
    return {"teachers": [teacher_clip_sets(n) for n in names], "wheel_clips": wheel,
            "disk_clips": disk_clips(paths) if paths else []}


def write_windows(teacher: str) -> Path:
    """Recompute a registered teacher's windows file from the selection rule (developers)."""
    from softtrack.motion.extract import load_embedded_clip
    from softtrack.provenance import write_json

    target = Path(__file__).resolve().parent.parent / "data" / windows_file(teacher)
    write_json(target, windows_document(load_embedded_clip(teacher=teacher), teacher))
    return target
