"""Placement of a reset against one control step of the evaluation environment, in one run.

The environment is the evaluation's batch: the four evaluation families x the three
development clips (12 environments, rigid ground, teacher). Placement is timed over 1,000
resets with phase-sampled start frames across those families and clips.
Target (terrain issue): a placement well under one control step (we require <= 0.25x).
"""

from __future__ import annotations

import time

import numpy as np

from softtrack.env.reference import EnvTask
from softtrack.eval.policies import TeacherPolicy
from softtrack.eval.rollout import TrackingRunner
from softtrack.motion.library import sample_start_frame, window_set
from softtrack.teacher import OnnxTeacher
from softtrack.terrain.families import EVALUATION_FAMILIES
from softtrack.terrain.map import build_map
from softtrack.terrain.placement import Placer, lookahead_path, place

RESETS = 1000


def main() -> dict:
    terrain = build_map(0)
    clips = window_set("dev")
    tasks = [EnvTask(f, c) for f in EVALUATION_FAMILIES for c in clips]
    runner = TrackingRunner(tasks, TeacherPolicy(OnnxTeacher()), placer=Placer(terrain, seed=0))
    for _ in range(20):
        runner.step()
    t = time.perf_counter()
    steps = 200
    for _ in range(steps):
        runner.step()
    env_step = (time.perf_counter() - t) / steps
    rng = np.random.default_rng(0)
    times = {f: [] for f in EVALUATION_FAMILIES}
    fallbacks = 0
    for k in range(RESETS):
        fam = EVALUATION_FAMILIES[k % 4]
        clip = clips[(k // 4) % 3]
        tiles = terrain.tiles_of(fam)
        tile = tiles[int(rng.integers(len(tiles)))]
        start = sample_start_frame(rng, clip.duration, clip.fps)
        path = lookahead_path(clip.root_pos[:, :2], start, clip.fps)
        t = time.perf_counter()
        rec = place(tile, path, rng)
        times[fam].append(time.perf_counter() - t)
        fallbacks += rec["fallback"]
    all_t = np.concatenate([np.array(v) for v in times.values()])
    mean = float(all_t.mean())
    ratio = mean / env_step
    print(f"control step of the evaluation environment ({len(tasks)} envs): {env_step * 1e3:.3f} ms "
          f"({env_step / len(tasks) * 1e3:.3f} ms per environment)")
    for f, v in times.items():
        print(f"placement {f:>11}: mean {np.mean(v) * 1e3:.3f} ms, p95 {np.percentile(v, 95) * 1e3:.3f} ms")
    print(f"placement mean {mean * 1e3:.3f} ms = {ratio:.3f} x one control step (target <= 0.25): "
          f"{'PASS' if ratio <= 0.25 else 'FAIL'}; fallbacks {fallbacks}/{RESETS}")
    return {"env_step_ms": env_step * 1e3, "envs": len(tasks), "placement_mean_ms": mean * 1e3,
            "placement_p95_ms": float(np.percentile(all_t, 95) * 1e3), "ratio": ratio,
            "fallback_fraction": fallbacks / RESETS, "pass": ratio <= 0.25}


if __name__ == "__main__":
    main()
