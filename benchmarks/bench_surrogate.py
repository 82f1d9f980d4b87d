"""Surrogate soil throughput, measured side by side in one run (CPU):

(a) one environment on surrogate soil vs the same on rigid ground (target >= 50 % of the rigid rate),
    with the default Warp kernel (and, for comparison, the NumPy reference implementation), and
    (a') with the hand-set preset (the default until 2026-12-17; the default is now the preset fitted to
    the 1 cm MPM reference, whose shear relaxation and floor term add work per point);
(b) the surrogate's own soil step for 64 environments vs 1, per environment (target >= 5x cheaper:
    "it is vectorised"). Checked on the NumPy implementation, whose cost is array-operation
    overhead that batching amortises; the Warp kernel is printed beside it: compiled, one thread per
    environment, it has almost nothing to amortise on a CPU and is cheaper per environment at
    every size;
(c) a 64-environment control step vs 64 sequential single-environment runs (target >= 1.5x);
(d) the surrogate tick vs a coarse-MPM tick of the same world (ratio printed).
"""

from __future__ import annotations

import time

import numpy as np

from softtrack.env.reference import EnvTask
from softtrack.eval.policies import TeacherPolicy
from softtrack.eval.rollout import TrackingRunner
from softtrack.host.scene import build_model
from softtrack.motion.library import window_set
from softtrack.soil.backend import LinkStates, WorldSpec
from softtrack.soil.config import SoilConfig
from softtrack.soil.coupling import collider_bodies_from_mujoco
from softtrack.soil.mpm import MPMSoil, cpu_profile
from softtrack.soil.setup import build_world
from softtrack.soil.surrogate import HANDSET_PRESET, SurrogateConfig, SurrogateSoil
from softtrack.teacher import BatchedTeacher, OnnxTeacher
from softtrack.terrain.geometry import bed_for_depth
from softtrack.terrain.map import build_map
from softtrack.terrain.placement import Placer

STEPS = 100


def _runner(tasks, soil: str, teacher, threads: int = 1, kernel: str = "warp", preset: str = SurrogateConfig().preset,
            device: str = "cpu"):
    placer = Placer(build_map(0), seed=0)
    host, coupling = (None, None)
    if soil != "rigid":
        soil_cfg = SoilConfig(backend=soil, surrogate=SurrogateConfig(kernel=kernel, preset=preset), device=device)
        host, coupling = build_world(soil_cfg, [t.family for t in tasks], placer, threads)
    return TrackingRunner(tasks, TeacherPolicy(teacher), host=host, placer=placer, coupling=coupling)


def _rate(runner, steps=STEPS) -> float:
    for _ in range(5):
        runner.step()
    t = time.perf_counter()
    for _ in range(steps):
        runner.step()
    return steps / (time.perf_counter() - t)


REPEATS = 5


def _interleaved(runners: dict) -> dict:
    """Control steps/s of each runner as the median of REPEATS blocks of STEPS, the runners taking
    turns, so a load spike or a reset's one-off tile compile (~0.2 s) lands in one block only."""
    rates = {k: [] for k in runners}
    for _ in range(REPEATS):
        for k, r in runners.items():
            rates[k].append(_rate(r))
    return {k: float(np.median(v)) for k, v in rates.items()}


def main(device: str = "cpu") -> dict:
    """``device``: the Warp kernels' device (the NumPy rows and the teacher stay on the CPU)."""
    teacher = OnnxTeacher()
    clip = window_set("dev")[0]
    runners = {"rigid": _runner([EnvTask("ground", clip)], "rigid", teacher),
               "sur": _runner([EnvTask("sand", clip)], "surrogate", teacher, device=device),
               "sur_np": _runner([EnvTask("sand", clip)], "surrogate", teacher, kernel="numpy")}
    runners["sur_hand"] = _runner([EnvTask("sand", clip)], "surrogate", teacher, preset=HANDSET_PRESET, device=device)
    rates = _interleaved(runners)
    rigid, sur, sur_np = rates["rigid"], rates["sur"], rates["sur_np"]
    a = sur / rigid
    print(f"(a) one environment: rigid {rigid:.0f} control steps/s, surrogate sand ({SurrogateConfig().preset}, "
          f"the default) {sur:.0f}/s: "
          f"{a * 100:.0f} % (target >= 50 %): {'PASS' if a >= 0.5 else 'FAIL'}  "
          f"[NumPy implementation: {sur_np:.0f}/s, {sur_np / rigid * 100:.0f} %]")
    # (a') the hand-set preset, for comparison (no shear relaxation, no floor term)
    a_hand = rates["sur_hand"] / rigid
    print(f"(a') the same with the {HANDSET_PRESET} preset: {rates['sur_hand']:.0f}/s: {a_hand * 100:.0f} %")
    # (b) the soil step alone, feet resting on the patch
    model, _ = build_model()
    bodies = collider_bodies_from_mujoco(model)
    tiles = build_map(0).tiles_of("mixed_rocks")
    bed = bed_for_depth(0.14)

    def soil_step_cost(n, kernel="numpy"):
        worlds = [WorldSpec(origin_xy=tiles[k % len(tiles)].origin, strips=tiles[k % len(tiles)].strips,
                            rocks=tiles[k % len(tiles)].rocks, bed=bed) for k in range(n)]
        soil = SurrogateSoil(worlds, bodies, SurrogateConfig(kernel=kernel), device=device if kernel == "warp" else "cpu")
        pos = np.tile(np.array([1.3, 0.5, 0.03]), (n, len(bodies), 1)) + soil.offset[:, None]
        links = LinkStates(pos=pos, quat=np.tile([1.0, 0, 0, 0], (n, len(bodies), 1)),
                           com_vel=np.zeros((n, len(bodies), 3)), ang_vel=np.zeros((n, len(bodies), 3)))
        soil.step(links)
        t = time.perf_counter()
        for _ in range(50):
            links.pos[..., 2] -= 1e-4
            soil.step(links)
        return (time.perf_counter() - t) / 50, soil, links

    t1, soil1, links1 = soil_step_cost(1)
    t64, _, _ = soil_step_cost(64)
    b = t1 / (t64 / 64)
    print(f"(b) surrogate soil step, NumPy: 1 env {t1 * 1e3:.3f} ms, 64 envs {t64 * 1e3:.2f} ms = {t64 / 64 * 1e3:.3f} ms "
          f"per env: {b:.1f}x cheaper per env (target >= 5x): {'PASS' if b >= 5 else 'FAIL'}")
    w1, _, _ = soil_step_cost(1, "warp")
    w64, _, _ = soil_step_cost(64, "warp")
    print(f"    Warp kernel (default): 1 env {w1 * 1e3:.3f} ms, 64 envs {w64 * 1e3:.2f} ms = {w64 / 64 * 1e3:.3f} ms "
          f"per env ({w1 / (w64 / 64):.1f}x); {t64 / w64:.1f}x cheaper than NumPy at 64, {t1 / w1:.1f}x at 1")
    # (c) 64 environments in one batch vs 64 sequential single-environment runs
    fams = ["sand"] * 16 + ["mud"] * 16 + ["mixed_rocks"] * 32
    clips = window_set("dev")
    tasks = [EnvTask(f, clips[k % 3]) for k, f in enumerate(fams)]
    steps_c = 20
    batch_onnx = _rate(_runner(tasks, "surrogate", teacher, threads=2, device=device), steps_c) * len(tasks)  # env-steps/s
    batch_rate = _rate(_runner(tasks, "surrogate", BatchedTeacher(teacher), threads=2, device=device), steps_c) * len(tasks)
    singles_time = 0.0
    for task in tasks[:8]:  # 8 of the 64, timed, scaled: the single runs are identical in cost
        r = _runner([task], "surrogate", teacher, device=device)
        for _ in range(5):
            r.step()
        t = time.perf_counter()
        for _ in range(steps_c):
            r.step()
        singles_time += time.perf_counter() - t
    seq_rate = 8 * steps_c / singles_time
    c = batch_rate / seq_rate
    print(f"(c) 64-env batch (2 host threads, batched PyTorch teacher) {batch_rate:.0f} env-steps/s "
          f"[ONNX row by row: {batch_onnx:.0f}] vs sequential single-env runs {seq_rate:.0f}: "
          f"{c:.2f}x (target >= 1.5x): {'PASS' if c >= 1.5 else 'FAIL'}")
    # (d) surrogate tick vs a coarse-MPM tick of one world
    world = WorldSpec(origin_xy=tiles[0].origin, strips=tiles[0].strips, rocks=tiles[0].rocks, bed=bed)
    mpm = MPMSoil([world], bodies, cpu_profile(0.08), device=device)
    mpm.step(links1)
    t = time.perf_counter()
    for _ in range(5):
        mpm.step(links1)
    t_mpm = (time.perf_counter() - t) / 5
    print(f"(d) one world, one tick: surrogate {w1 * 1e3:.3f} ms (Warp; NumPy {t1 * 1e3:.3f}) vs coarse MPM (8 cm) "
          f"{t_mpm * 1e3:.0f} ms: {t_mpm / w1:.0f}x")
    return {"a_surrogate_over_rigid_rate": a, "a_handset_preset_over_rigid_rate": a_hand,
            "a_numpy_over_rigid_rate": sur_np / rigid, "b_per_env_speedup_64": b,
            "b_warp_per_env_speedup_64": w1 / (w64 / 64), "c_batch_over_sequential": c,
            "d_mpm_over_surrogate_tick": t_mpm / w1,
            "pass": a >= 0.5 and b >= 5 and c >= 1.5}


if __name__ == "__main__":
    main()
