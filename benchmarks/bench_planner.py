"""The planner's cost (issue 33): planning steps per second at the default K and H, side by side with
the plain evaluation loop on the same environments, measured in one run.

Both loops run the three dev clips on mud (the default surrogate, observation noise on, one thread),
from the same warmed-up state. Plain: the teacher alone, one control step of the three environments
per call. Planned: ``--policy planner`` at its defaults (K 16, H 40, replanning every 2 steps), whose
trials run as the K x 3 environments of one batched trial host. The bar: a planned control step costs
at most 1.5 x K*H/interval plain batched control steps (the planning work is K*H/interval trial steps
of every environment per control step, batched; the rest is cloning and bookkeeping).
Run: `make bench` or `.venv/bin/python benchmarks/bench_planner.py`.
"""

from __future__ import annotations

import time

TARGET = 1.5


def _runner(family: str, device: str = "cpu"):
    from softtrack.env.observations import ObservationNoise
    from softtrack.env.reference import EnvTask
    from softtrack.eval.policies import TeacherPolicy
    from softtrack.eval.rollout import TrackingRunner
    from softtrack.motion.library import window_set
    from softtrack.policy.teachers import load_teacher
    from softtrack.soil.config import SoilConfig
    from softtrack.soil.setup import build_world
    from softtrack.terrain.map import build_map
    from softtrack.terrain.placement import PlacementConfig, Placer

    teacher = load_teacher(None)
    clips = window_set("dev")
    tasks = [EnvTask(family, c) for c in clips]
    placer = Placer(build_map(0), PlacementConfig(), seed=23)
    soil = SoilConfig(backend="surrogate", device=device)
    host, coupling = build_world(soil, [family] * len(tasks), placer, drive=teacher.drive)
    runner = TrackingRunner(tasks, TeacherPolicy(teacher), seed=23, host=host, placer=placer, coupling=coupling,
                            obs_noise=ObservationNoise())
    return runner, teacher


def measure(samples: int | None = None, horizon: int | None = None, interval: int | None = None,
            family: str = "mud", warm: int = 20, plain_steps: int = 100, planned_steps: int = 8,
            device: str = "cpu") -> dict:
    """K, H and the interval default to the planner's own defaults (PlannerConfig)."""
    from softtrack.planner.config import PlannerConfig
    from softtrack.planner.sampling import PlannerPolicy

    d = PlannerConfig()
    samples, horizon = samples or d.samples, horizon or d.horizon
    interval = interval or d.interval

    runner, teacher = _runner(family, device)
    for _ in range(warm):
        runner.step()
    t = time.perf_counter()
    for _ in range(plain_steps):
        runner.step()
    plain = (time.perf_counter() - t) / plain_steps
    cfg = PlannerConfig(samples=samples, horizon=horizon, interval=interval)
    planner = PlannerPolicy(teacher, cfg, seed=23)
    planner.bind(runner)
    planner.start(runner.n)
    runner.policy = planner
    runner.step()  # the first planning step (trial arrays allocated, kernels warm)
    runner.step()
    planned_steps = max(interval, planned_steps - planned_steps % interval)  # whole replanning periods
    t = time.perf_counter()
    for _ in range(planned_steps):
        runner.step()
    planned = (time.perf_counter() - t) / planned_steps
    budget = samples * horizon / interval
    ratio = planned / (budget * plain)
    n = runner.n
    return {"family": family, "environments": n, "samples": samples, "horizon": horizon, "interval": interval,
            "plain_ms_per_control_step": plain * 1e3, "plain_env_steps_per_s": n / plain,
            "planned_ms_per_control_step": planned * 1e3,
            "planning_steps_per_s": 1 / (planned * interval),
            "trial_env_steps_per_s": n * budget / planned,
            "planned_over_plain": planned / plain, "k_h_over_interval": budget,
            "ratio_to_budget": ratio, "target_ratio": TARGET, "pass": ratio <= TARGET,
            "realtime_factor_planned": 0.02 / planned,
            "trial_host": "MuJoCo C on the CPU (one thread); the trial surrogate soil on " + device,
            "privileged": True}


def main(device: str = "cpu") -> dict:
    r = measure(device=device)
    print(f"plain loop, {r['environments']} mud environments: {r['plain_ms_per_control_step']:.2f} ms per control step "
          f"({r['plain_env_steps_per_s']:.0f} env-steps/s)")
    print(f"planner K {r['samples']} H {r['horizon']} interval {r['interval']}: {r['planned_ms_per_control_step']:.0f} ms "
          f"per control step, {r['planning_steps_per_s']:.2f} planning steps/s, {r['trial_env_steps_per_s']:.0f} "
          f"trial env-steps/s ({1 / r['realtime_factor_planned']:.0f}x slower than real time)")
    print(f"planned / plain = {r['planned_over_plain']:.0f} against K*H/interval = {r['k_h_over_interval']:.0f}: "
          f"ratio {r['ratio_to_budget']:.2f} (target <= {TARGET}): {'PASS' if r['pass'] else 'FAIL'}")
    return r


if __name__ == "__main__":
    main()
