"""The MPC's cost (docs/mpc.md): its real-time factor for one robot at the defaults with 1 and 2 host threads, and
its trials' stepping cost against bare MuJoCo stepping of the same environments, measured side by side in one run.

One robot: the first dev clip on mud (the calibrated default surrogate, observation noise on), `--policy mpc` at
its defaults (K 16, H 40, replanning every 2 control steps, noisy estimate, RLS identification). Real-time factor:
robot time over wall time of whole replanning periods, after a warm-up.

The floor: the three dev clips on mud, the MPC's trials loaded from its estimate (K x 3 trial environments); the
trials' rollout (H control steps of every trial: teacher, PD, MuJoCo ticks, the model soil, the score) per trial
env-step, against the bare MuJoCo stepping of the same environments: the mj_step2 + mj_step1 calls of those very
ticks, timed inside the same rollout (the same states, contacts and forces; stepping the trial MjData again without
the soil would move the robots differently). Bar: at most 1.3 x. The parts (teacher, model soil, the rest) say
where the difference goes.
Run: `make bench` or `.venv/bin/python benchmarks/bench_mpc.py`.
"""

from __future__ import annotations

import time

import numpy as np

TARGET = 1.3


def _runner(clips: int, threads: int, device: str = "cpu", planner=None):
    from softtrack.env.observations import ObservationNoise
    from softtrack.env.reference import EnvTask
    from softtrack.eval.rollout import TrackingRunner
    from softtrack.motion.library import window_set
    from softtrack.planner.config import MPCConfig, PlannerConfig
    from softtrack.planner.mpc import MPCPolicy
    from softtrack.policy.teachers import load_teacher
    from softtrack.soil.config import SoilConfig
    from softtrack.soil.setup import build_world
    from softtrack.terrain.map import build_map
    from softtrack.terrain.placement import PlacementConfig, Placer

    teacher = load_teacher(None)
    tasks = [EnvTask("mud", c) for c in window_set("dev")[:clips]]
    placer = Placer(build_map(0), PlacementConfig(), seed=23)
    host, coupling = build_world(SoilConfig(backend="surrogate", device=device), ["mud"] * len(tasks), placer,
                                 host_threads=threads, drive=teacher.drive)
    policy = MPCPolicy(teacher, planner or PlannerConfig(), MPCConfig(), seed=23)
    runner = TrackingRunner(tasks, policy, seed=23, host=host, placer=placer, coupling=coupling,
                            obs_noise=ObservationNoise())
    return runner, policy, teacher


def realtime_factor(threads: int, steps: int = 8, device: str = "cpu", planner=None) -> dict:
    runner, policy, _ = _runner(1, threads, device, planner)
    for _ in range(4):  # the first planning steps: arrays allocated, kernels warm
        runner.step()
    t = time.perf_counter()
    for _ in range(steps):
        runner.step()
    wall = time.perf_counter() - t
    robot = steps * runner.host.control_dt
    return {"host_threads": threads, "control_steps": steps, "wall_s": wall, "realtime_factor": robot / wall,
            "s_per_control_step": wall / steps, "planning_s_per_planning_step": wall / (steps / policy.cfg.interval)}


def trial_floor(reps: int = 2, device: str = "cpu", planner=None) -> dict:
    import mujoco

    runner, policy, teacher = _runner(3, 1, device, planner)
    for _ in range(10):
        runner.step()
    w, cfg = policy.world, policy.cfg
    inp = runner.policy_input()
    policy.estimate.update(inp, inp.ref_anchor_pos, runner.core.ep_steps * runner.host.control_dt)
    mean = teacher.act(inp.teacher)
    trials = w.k * w.n
    flat = policy.candidates().reshape(trials, cfg.knots, len(policy.legs))
    first = np.tile(mean, (w.k, 1))
    import softtrack.host.mujoco_host as host_module

    class TimedMujoco:  # mujoco as the host module sees it, with its two stepping calls timed
        def __init__(self):
            self.s = 0.0

        def __getattr__(self, name):
            return getattr(mujoco, name)

        def mj_step1(self, m, d):
            t = time.perf_counter()
            mujoco.mj_step1(m, d)
            self.s += time.perf_counter() - t

        def mj_step2(self, m, d):
            t = time.perf_counter()
            mujoco.mj_step2(m, d)
            self.s += time.perf_counter() - t

    timed = TimedMujoco()
    best = {"trial": np.inf, "teacher": np.inf, "mujoco": np.inf}
    for _ in range(reps):
        policy._load_trials()
        t_teacher = 0.0
        host_module.mujoco, timed.s = timed, 0.0
        try:
            t = time.perf_counter()
            score = np.zeros(trials)
            for s in range(cfg.horizon):
                if s == 0:
                    base = first
                else:
                    t1 = time.perf_counter()
                    base = teacher.act(w.observation())
                    t_teacher += time.perf_counter() - t1
                score += w.step(base + policy.correction(flat, s))
            wall = time.perf_counter() - t
        finally:
            host_module.mujoco = mujoco
        if wall < best["trial"]:
            best = {"trial": wall, "teacher": t_teacher, "mujoco": timed.s}
    soil_s = _model_soil_share(w, policy, cfg, teacher, first, flat)
    env_steps = trials * cfg.horizon
    us = {k: v / env_steps * 1e6 for k, v in best.items()}
    ratio = best["trial"] / best["mujoco"]
    return {"trial_environments": trials, "horizon": cfg.horizon, "trial_us_per_env_step": us["trial"],
            "bare_mujoco_us_per_env_step": us["mujoco"], "ratio": ratio, "target_ratio": TARGET,
            "parts_us_per_env_step": {"mujoco_step": us["mujoco"], "teacher": us["teacher"],
                                      "model_soil": soil_s / env_steps * 1e6,
                                      "rest_pd_coupling_score_python": us["trial"] - us["mujoco"] - us["teacher"]
                                      - soil_s / env_steps * 1e6},
            "floor": "the MuJoCo calls (mj_step2 + mj_step1) of the trials' own ticks, timed inside the same rollout",
            "pass": ratio <= TARGET}


def _model_soil_share(w, policy, cfg, teacher, first, flat) -> float:
    """Seconds the trials' model soil (its Warp step) takes in one rollout, timed around the soil's step."""
    soil = w.coupling.soil if w.coupling is not None else None
    if soil is None:
        return 0.0
    inner, total = soil.step, [0.0]

    def timed_step(links, collider_mass=None):
        t = time.perf_counter()
        out = inner(links, collider_mass=collider_mass)
        total[0] += time.perf_counter() - t
        return out

    policy._load_trials()
    soil.step = timed_step
    try:
        for s in range(cfg.horizon):
            base = first if s == 0 else teacher.act(w.observation())
            w.step(base + policy.correction(flat, s))
    finally:
        del soil.step
    return total[0]


def measure(device: str = "cpu", rtf_steps: int = 8, reps: int = 2, planner=None) -> dict:
    """``planner``: a PlannerConfig in place of the defaults (the GPU script's --quick form)."""
    rows = [realtime_factor(t, rtf_steps, device, planner) for t in (1, 2)]
    floor = trial_floor(reps, device, planner)
    return {"realtime": rows, "floor": floor, "pass": floor["pass"], "ratio": floor["ratio"],
            "defaults": "K 16, H 40, interval 2, noisy estimate, RLS identification, one robot on mud (dev0)",
            "host": "MuJoCo C on the CPU; the model and trial soils on " + device}


def main(device: str = "cpu") -> dict:
    r = measure(device)
    for row in r["realtime"]:
        print(f"mpc, one robot on mud, {row['host_threads']} host thread(s): real-time factor "
              f"{row['realtime_factor']:.3f} ({row['s_per_control_step'] * 1e3:.0f} ms per 20 ms control step)")
    f = r["floor"]
    print(f"trials ({f['trial_environments']} environments x H {f['horizon']}): {f['trial_us_per_env_step']:.0f} us per "
          f"trial env-step against bare MuJoCo {f['bare_mujoco_us_per_env_step']:.0f} us: ratio {f['ratio']:.2f} "
          f"(target <= {TARGET}): {'PASS' if f['pass'] else 'FAIL'}")
    p = f["parts_us_per_env_step"]
    print(f"  per trial env-step: MuJoCo {p['mujoco_step']:.0f} us, teacher {p['teacher']:.0f} us, model soil "
          f"{p['model_soil']:.0f} us, PD + coupling + score + Python {p['rest_pd_coupling_score_python']:.0f} us")
    return r


if __name__ == "__main__":
    main()
