"""The GPU rows, in one command of at most ten minutes (past-one-machine issue, item 6):

    .venv/bin/python benchmarks/gpu_check.py --device cuda:0 --out gpu_check.json

- MPM at the report's 2 cm voxel (sparse grid on CUDA, as the report ran it) for 1 / 4 / 16 sand
  worlds in one `separate_worlds` solve: the coupled tick (host tick + link states + MPM step +
  wrenches), median over ticks, and the particles per world;
- CUDA graph capture (`--mpm.graph`) vs none: the same coupled tick with the material step replayed as
  a CUDA graph, at 4 worlds (a rebuildable sparse grid), with the largest wrench difference after the
  same ticks from the same start (on the CPU graph capture is off: the row says so);
- the MuJoCo Warp host (`--host mjwarp`) at 1,024 and 4,096 environments: environment-steps per second;
- training transitions per second at 64 environments, cpu and report profiles, with the networks
  on --device;
- the planner (issue 33) at its defaults: trials on the CPU MuJoCo host (there is no Warp host path for
  soil tiles), the trial surrogate soil on --device, and its ratio to the plain loop.

Every row is measured in this one run and written with the device's name to one JSON file (atomic
write); a row that fails records its error and the others still run. `--quick` shrinks every row
(coarse voxel, 1 / 2 worlds, 4 environments) so the script itself is checked on a CPU
(tests/test_gpu_check.py runs it with --device cpu --quick). The README holds its GPU numbers only
once someone has run it on a GPU.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _error(e: Exception) -> str:
    text = str(e).splitlines()[0] if str(e) else ""
    return f"{type(e).__name__}: {text}"


def _coupled_ticks(device: str, voxel: float, n: int, ticks: int, graph: str) -> dict:
    """``ticks`` timed coupled ticks of ``n`` sand worlds after 3 untimed ones (graph: --mpm.graph)."""
    from dataclasses import replace

    from bench_mpm import _setup  # noqa: E402  (benchmarks are scripts, not a package)
    from softtrack.soil.coupling import HostSoilCoupling
    from softtrack.soil.mpm import MPMConfig, cpu_profile
    from softtrack.terrain.map import build_map

    tiles = build_map(0).tiles_of("sand")
    # the report's sparse grid on CUDA; the CPU has only the fixed grid (newton 1.8)
    cfg = replace(MPMConfig(voxel=voxel) if device.startswith("cuda") else cpu_profile(voxel), graph=graph)
    host, soil, bodies = _setup(n, tiles[:n], cfg, device)
    coupling = HostSoilCoupling(host, soil, list(range(n)), bodies)
    host.set_command(np.zeros((n, 29)))
    for _ in range(3):
        host.tick()
        coupling(host)
    times = []
    for _ in range(ticks):
        t = time.perf_counter()
        host.tick()
        coupling(host)
        times.append(time.perf_counter() - t)
    return {"worlds": n, "voxel_m": voxel, "grid": soil.cfg.grid_type, "graph_capture": soil.graph,
            "config_notes": soil.config_notes, "particles_per_world": int(soil.particle_counts[0]),
            "coupled_tick_ms_median": float(np.median(times) * 1e3), "ticks": ticks, "_wrench": soil.wrench.copy()}


def mpm_rows(device: str, voxel: float, counts: tuple[int, ...], ticks: int) -> list[dict]:
    rows = []
    for n in counts:
        t0 = time.perf_counter()
        try:
            row = _coupled_ticks(device, voxel, n, ticks, "off")  # the report's grid, no graph
            row.pop("_wrench")
            rows.append({**row, "wall_s": round(time.perf_counter() - t0, 1)})
        except Exception as e:  # noqa: BLE001  (recorded; the other rows still run)
            rows.append({"worlds": n, "voxel_m": voxel, "error": _error(e)})
    return rows


def graph_rows(device: str, voxel: float, n: int, ticks: int) -> dict:
    """The same coupled ticks without and with CUDA graph capture (--mpm.graph off / auto)."""
    t0 = time.perf_counter()
    try:
        off = _coupled_ticks(device, voxel, n, ticks, "off")
        on = _coupled_ticks(device, voxel, n, ticks, "auto")
        diff = float(np.abs(off.pop("_wrench") - on.pop("_wrench")).max())
        return {"off": off, "auto": on, "graph_captured": on["graph_capture"],
                "tick_speedup": off["coupled_tick_ms_median"] / on["coupled_tick_ms_median"],
                "max_wrench_difference": diff, "wall_s": round(time.perf_counter() - t0, 1)}
    except Exception as e:  # noqa: BLE001
        return {"worlds": n, "voxel_m": voxel, "error": _error(e)}


def training_rows(device: str, envs: int, rollouts: int) -> list[dict]:
    import bench_train

    rows = []
    for profile in ("cpu", "report"):
        try:
            r = bench_train.measure(envs, profile, rollouts, device)
            rows.append({"profile": profile, "envs": envs, "device": device, "transitions": r["transitions"],
                         "transitions_per_s": r["transitions_per_s"]})
        except Exception as e:  # noqa: BLE001
            rows.append({"profile": profile, "envs": envs, "error": _error(e)})
    return rows


def mjwarp_rows(device: str, counts: tuple[int, ...], steps: int) -> list[dict]:
    """MuJoCo Warp host environment-steps per second (control steps of 4 ticks), every world starting
    at the first dev clip's first frame and holding its pose (zero command)."""
    from softtrack.env.reference import reference_state
    from softtrack.host.mjwarp_host import MjWarpHost
    from softtrack.host.mujoco_host import RobotState
    from softtrack.motion.library import window_set

    st = reference_state(window_set("dev")[0], 0)
    rows = []
    for n in counts:
        try:
            t0 = time.perf_counter()
            host = MjWarpHost(n, device=device)
            host.reset(np.arange(n), RobotState(*[np.repeat(np.atleast_2d(getattr(st, f)), n, axis=0)
                                                  for f in RobotState.__dataclass_fields__]))
            cmd = np.zeros((n, 29))
            host.step(cmd)  # kernels compile here
            t = time.perf_counter()
            for _ in range(steps):
                host.step(cmd)
            wall = time.perf_counter() - t
            rows.append({"environments": n, "control_steps": steps, "env_steps_per_s": n * steps / wall,
                         "setup_and_compile_s": round(t - t0, 1)})
        except Exception as e:  # noqa: BLE001
            rows.append({"environments": n, "error": _error(e)})
    return rows


def planner_rows(device: str, quick: bool) -> dict:
    """The planner (issue 33) at its defaults on the three dev clips on mud: its trials run on the MuJoCo C
    host on the CPU (the MuJoCo Warp host carries flat rigid ground only, no soil tiles), the trial surrogate
    soil on --device; the ratio to the plain loop as in `make bench`."""
    import bench_planner

    t0 = time.perf_counter()
    try:
        r = (bench_planner.measure(samples=2, horizon=2, interval=1, warm=2, plain_steps=2, planned_steps=2,
                                   device=device) if quick else bench_planner.measure(device=device))
        return {**r, "wall_s": round(time.perf_counter() - t0, 1),
                "note": "trials on the CPU MuJoCo host only (no Warp host path for soil tiles); privileged planner"}
    except Exception as e:  # noqa: BLE001
        return {"error": _error(e)}


def mpc_rows(device: str, quick: bool) -> dict:
    """The MPC (issue 43) at its defaults: real-time factor for one robot with 1 and 2 host threads and the trials'
    stepping cost against bare MuJoCo, as in `make bench`; its trials run on the MuJoCo C host on the CPU, the model
    and trial soils on --device."""
    import bench_mpc

    t0 = time.perf_counter()
    try:
        from softtrack.planner.config import PlannerConfig

        small = PlannerConfig(samples=2, horizon=2, interval=2) if quick else None
        r = bench_mpc.measure(device=device, rtf_steps=2 if quick else 8, reps=1 if quick else 2, planner=small)
        return {**r, "wall_s": round(time.perf_counter() - t0, 1),
                "note": "trials on the CPU MuJoCo host only (no Warp host path for soil tiles)"}
    except Exception as e:  # noqa: BLE001
        return {"error": _error(e)}


def device_info(device: str) -> dict:
    info = {"device": device, "python": platform.python_version(), "machine": platform.machine()}
    try:
        import torch

        info["torch"] = torch.__version__
        if device.startswith("cuda") and torch.cuda.is_available():
            info["gpu"] = torch.cuda.get_device_name(torch.device(device))
    except Exception as e:  # noqa: BLE001
        info["torch_error"] = str(e)
    return info


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda:0", help="cuda, cuda:N or cpu (cpu: only with --quick, a check of the script)")
    ap.add_argument("--out", type=Path, default=Path("gpu_check.json"), help="JSON file to write (atomically)")
    ap.add_argument("--quick", action="store_true", help="tiny rows (8 cm voxel, 1 and 2 worlds, 4 environments)")
    args = ap.parse_args(argv)
    from softtrack.provenance import write_json
    from softtrack.soil.config import check_device

    check_device(args.device)
    t0 = time.perf_counter()
    quick = args.quick
    result = {
        "what": "benchmarks/gpu_check.py: the report-grid rows of the past-one-machine issue",
        "date_unix": time.time(), "quick": quick, **device_info(args.device),
        "mpm": mpm_rows(args.device, 0.08 if quick else 0.02, (1, 2) if quick else (1, 4, 16), 3 if quick else 20),
        "graph_capture": graph_rows(args.device, 0.08 if quick else 0.02, 1 if quick else 4, 3 if quick else 20),
        "mjwarp_host": mjwarp_rows(args.device, (4,) if quick else (1024, 4096), 2 if quick else 50),
        "training": training_rows(args.device, 4 if quick else 64, 1 if quick else 2),
        "planner": planner_rows(args.device, quick),
        "mpc": mpc_rows(args.device, quick),
    }
    result["wall_s"] = round(time.perf_counter() - t0, 1)
    write_json(args.out, result)
    print(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
