"""How alike are the dev clips and the other windows of the teacher's reference, as motion?

For every 1 s snippet of a dev clip (10 samples 0.1 s apart; a snippet starts every 0.1 s), the
distance to the nearest 1 s snippet of each other window set: RMS over the 29 joint angles (rad),
and RMS over the pelvis's heading-frame planar velocity (m/s) and yaw rate / 3 (rad/s), each at
the original timing or played faster (`--rates`). Medians over each dev clip's snippets.
Independent of any policy: a measure of how much of the judged motion the training windows hold.

    python experiments/motion_overlap.py --out docs/data/motion_overlap_2026-12-20.json

Journal entry:
    docs/journal/2026-12-20-training-motions-and-root-reward.md
(an experiment script, kept with the entries that use it: run it from the repository root)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from softtrack.motion.library import resolve_clips
from softtrack.provenance import write_json
from softtrack.rotations import yaw_of

SNIPPET_SAMPLES, SPACING_S, STRIDE_S = 10, 0.1, 0.1


def _windows(series: np.ndarray, fps: float) -> np.ndarray:
    step, stride = int(round(SPACING_S * fps)), int(round(STRIDE_S * fps))
    starts = np.arange(0, len(series) - step * SNIPPET_SAMPLES + 1, stride)
    idx = starts[:, None] + step * np.arange(SNIPPET_SAMPLES)[None, :]
    return series[idx].reshape(len(starts), -1)


def features(clip) -> dict[str, np.ndarray]:
    r = clip.body_index("pelvis")
    yaw = yaw_of(clip.body_quat_w[:, r])
    v = clip.body_lin_vel_w[:, r, :2]
    c, s = np.cos(yaw), np.sin(yaw)
    root = np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1], clip.body_ang_vel_w[:, r, 2] / 3], 1)
    return {"joint_angles_rad": _windows(clip.joint_pos, clip.fps), "root_motion": _windows(root, clip.fps)}


def nearest_rms(query: np.ndarray, pool: np.ndarray) -> np.ndarray:
    d2 = (query ** 2).sum(1)[:, None] + (pool ** 2).sum(1)[None, :] - 2 * query @ pool.T
    return np.sqrt(np.maximum(d2.min(1), 0.0) / query.shape[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", type=float, nargs="+", default=[1.0, 1.25, 1.5], help="playback rates of the pools")
    ap.add_argument("--out", default=None, help="JSON file to write (atomically)")
    a = ap.parse_args()
    dev = resolve_clips(("dev",))
    windows = resolve_clips(("train", "reserved"))
    pools = {"other_dev_clips": None}
    pools.update({f"{p}@{r:g}": resolve_clips((f"{p}@{r:g}",)) for p in ("train", "reserved") for r in a.rates})
    feats = {c.name: features(c) for c in dev + windows + [c for clips in pools.values() if clips for c in clips]}
    rates = " ".join(f"{r:g}" for r in a.rates)
    result = {"about": " ".join(__doc__.split("\n\n")[1].split()),
              "command": f"python experiments/motion_overlap.py --rates {rates}", "dev": {}}
    keys = ("joint_angles_rad", "root_motion")
    for d in dev:
        def median_nearest(clips, key):
            pool = np.concatenate([feats[c.name][key] for c in clips])
            return round(float(np.median(nearest_rms(feats[d.name][key], pool))), 4)

        row = {key: {name: median_nearest(clips if clips is not None else [c for c in dev if c.name != d.name], key)
                     for name, clips in pools.items()} for key in keys}
        row["per_window"] = {key: {w.name: median_nearest([w], key) for w in windows} for key in keys}
        result["dev"][d.name] = row
        print(d.name, row)
    if a.out:
        write_json(Path(a.out), result)


if __name__ == "__main__":
    main()
