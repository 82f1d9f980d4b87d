"""Full evaluation loop (teacher + host + terminations + metrics, one environment) against a
bare loop of MuJoCo stepping plus the same ONNX call, measured side by side in one run.

The bare loop replays the full loop's own joint targets and observations on the same
initial state, so both integrate the same trajectory (same contacts) and make the same
ONNX calls; the difference is everything softtrack adds around them.
Target (foundation issue): full loop within 1.5x of the bare loop.
Run: `make bench` or `.venv/bin/python benchmarks/bench_eval_loop.py`.
"""

from __future__ import annotations

import time

import mujoco
import numpy as np

from softtrack.env.reference import EnvTask
from softtrack.eval.policies import TeacherPolicy
from softtrack.eval.rollout import TrackingRunner
from softtrack.host.scene import DECIMATION
from softtrack.motion.library import window_set
from softtrack.teacher import OnnxTeacher

STEPS = 390  # inside the 8 s development clip: no reset in the window
REPEATS = 15


def main() -> dict:
    teacher = OnnxTeacher()
    clip = window_set("dev")[1]
    obs_log, tgt_log = [], []
    policy = TeacherPolicy(teacher)

    def recording_policy(inp):
        obs_log.append(np.asarray(inp.teacher, np.float32).copy())
        return policy(inp)

    runner = TrackingRunner([EnvTask("ground", clip)], recording_policy)
    host = runner.host
    model, data = host.model, host.datas[0]
    act = host.act_id
    full, bare = [], []
    for rep in range(REPEATS):
        runner._reset(0)
        runner._buf = host.gather(runner._buf)
        obs_log.clear()
        tgt_log.clear()
        t = time.perf_counter()
        for _ in range(STEPS):
            runner.step()
            tgt_log.append(host.targets[0].copy())
        full.append(time.perf_counter() - t)
        final_full = data.qpos.copy()
        obs_rec, tgt_rec = np.stack(obs_log), np.stack(tgt_log)
        runner._reset(0)
        t = time.perf_counter()
        for k in range(STEPS):
            teacher.act(obs_rec[k])
            data.ctrl[act] = tgt_rec[k]
            for _ in range(DECIMATION):
                mujoco.mj_step(model, data)
        bare.append(time.perf_counter() - t)
        if rep == 0:
            drift = float(np.abs(data.qpos - final_full).max())
    b, f = min(bare) / STEPS, min(full) / STEPS
    ratio = f / b
    print(f"bare loop (mj_step x{DECIMATION} + ONNX, replayed targets): {b * 1e3:.3f} ms/step ({1 / b:.0f} steps/s)")
    print(f"full loop (teacher obs + host + terminations + metrics): {f * 1e3:.3f} ms/step "
          f"({1 / f:.0f} control steps/s, {0.02 / f:.1f}x real time)")
    print(f"same trajectory check: max |qpos difference| at the end = {drift:.2e}")
    print(f"ratio full/bare = {ratio:.3f} (target <= 1.5): {'PASS' if ratio <= 1.5 else 'FAIL'}")
    return {"bare_ms_per_step": b * 1e3, "full_ms_per_step": f * 1e3, "ratio_full_over_bare": ratio,
            "full_control_steps_per_s": 1 / f, "full_realtime_factor": 0.02 / f, "trajectory_drift": drift,
            "target_ratio": 1.5, "pass": ratio <= 1.5}


if __name__ == "__main__":
    main()
