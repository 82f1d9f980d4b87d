"""Newton MPM soil: coupled tick vs a bare MPM step of the same world, and four worlds in one
``separate_worlds`` solve vs four sequential single-world solves, measured in one run (CPU,
coarse voxel). Targets (soil issue): coupling overhead <= 10 %; the batch ratio is printed.

Also the cost of moving a world to another tile at a reset (report section 8: every reset on a free
tile), against one coupled control step (4 ticks) of the same worlds: a tile of the same layout
moves the world's offset; a rock tile of another layout rebuilds the Newton model (printed, no
target: the report recreated one worker world per reset, whose cost it did not report).

The overhead is the coupled tick's time outside Newton's solver step (host tick, link states,
free-velocity correction, impulse read-back, wrenches) relative to the solver step inside that
same tick: the implicit solver's iteration count depends on the state, so comparing against a
separately timed bare step (also printed) mixes solver variation into the coupling's cost.
"""

from __future__ import annotations

import time

import numpy as np

from softtrack.env.reference import reference_state
from softtrack.host.mujoco_host import MujocoHost
from softtrack.motion.library import window_set
from softtrack.soil.backend import WorldSpec
from softtrack.soil.coupling import HostSoilCoupling, collider_bodies_from_mujoco
from softtrack.soil.mpm import MPMSoil, cpu_profile
from softtrack.terrain.geometry import bed_for_depth
from softtrack.terrain.map import build_map
from softtrack.terrain.rigid import rigid_boxes

VOXEL = 0.08
TICKS = 20


def _setup(n_worlds: int, tiles, cfg=None, device: str = "cpu"):
    """Host and MPM soil for sand worlds on ``tiles``, robots at the first dev clip's start (``cfg``:
    the MPM settings, default the coarse CPU profile; ``device``: the soil's Warp device)."""
    bed = bed_for_depth(0.14)
    host = MujocoHost(n_worlds, rigid_parts=[rigid_boxes(t.origin, t.strips, t.rocks, bed) for t in tiles],
                      tile_keys=[t.index for t in tiles])
    clip = window_set("dev")[0]
    bodies = collider_bodies_from_mujoco(host.model)
    worlds = [WorldSpec(origin_xy=t.origin, strips=t.strips, rocks=t.rocks, bed=bed) for t in tiles]
    soil = MPMSoil(worlds, bodies, cfg or cpu_profile(VOXEL), dt=host.dt, device=device)
    for e, t in enumerate(tiles):
        st = reference_state(clip, 0)
        st.root_pos = st.root_pos + np.r_[t.origin + np.array([1.3, 0.5]) - clip.root_pos[0, :2], 0.0]
        host.reset([e], st)
    return host, soil, bodies


def main(device: str = "cpu") -> dict:
    """``device``: the soil's Warp device (make bench DEVICE=...)."""
    tiles = build_map(0).tiles_of("sand")[:4]
    host, soil, bodies = _setup(1, tiles[:1], device=device)
    coupling = HostSoilCoupling(host, soil, [0], bodies)
    host.set_command(np.zeros((1, 29)))
    for _ in range(3):
        host.tick()
        coupling(host)
    coupled, bare, inside = [], [], []
    solver_step = soil.solver.step

    def timed_step(*args):
        t0 = time.perf_counter()
        solver_step(*args)
        inside.append(time.perf_counter() - t0)

    for _ in range(TICKS):
        soil.solver.step = timed_step
        t = time.perf_counter()
        host.tick()
        coupling(host)
        coupled.append(time.perf_counter() - t)
        soil.solver.step = solver_step
        t = time.perf_counter()
        soil.solver.step(soil.state, soil.state, None, None, soil.dt)  # the same world, no coupling
        bare.append(time.perf_counter() - t)
    c, b = np.median(coupled), np.median(bare)
    outside = np.median(np.array(coupled) - np.array(inside))
    overhead = outside / np.median(inside)
    print(f"coupled tick (host + link states + MPM + wrenches): {c * 1e3:.1f} ms, of which {outside * 1e3:.2f} ms outside "
          f"the solver step: overhead {overhead * 100:.1f} % (target <= 10 %): {'PASS' if overhead <= 0.10 else 'FAIL'}; "
          f"a separately timed bare MPM step: {b * 1e3:.1f} ms ({(c / b - 1) * 100:+.1f} %, solver variation included)")
    # four worlds: one solve (--mpm.solve joint) vs four sequential solves (what --mpm.solve per-world steps)
    _, batch, _ = _setup(4, tiles, device=device)
    singles = [_setup(1, [t], device=device)[1] for t in tiles]
    for s in [batch, *singles]:
        s.solver.step(s.state, s.state, None, None, s.dt)
    tb, ts = [], []
    for _ in range(5):
        t = time.perf_counter()
        batch.solver.step(batch.state, batch.state, None, None, batch.dt)
        tb.append(time.perf_counter() - t)
        t = time.perf_counter()
        for s in singles:
            s.solver.step(s.state, s.state, None, None, s.dt)
        ts.append(time.perf_counter() - t)
    ratio = np.median(ts) / np.median(tb)
    print(f"4 worlds: one separate_worlds solve {np.median(tb) * 1e3:.0f} ms vs 4 sequential solves "
          f"{np.median(ts) * 1e3:.0f} ms: sequential/batched = {ratio:.2f} (voxel {VOXEL} m, "
          f"{soil.particle_counts[0]} particles per world, CPU)")
    # moving world 0 of two mixed_rocks worlds to other tiles at a reset: same layout vs a rebuild
    from softtrack.soil.setup import move_to_tile

    rocks = build_map(0).tiles_of("mixed_rocks")[:4]
    host2, soil2, bodies2 = _setup(2, rocks[:2], device=device)
    c2 = HostSoilCoupling(host2, soil2, [0, 1], bodies2)
    host2.on_tick = c2
    host2.step(np.zeros((2, 29)))
    t = time.perf_counter()
    host2.step(np.zeros((2, 29)))
    step_s = time.perf_counter() - t
    t = time.perf_counter()
    move_to_tile(host2, c2, 0, rocks[2], 0.14)
    move_s = time.perf_counter() - t
    sand = build_map(0).tiles_of("sand")[:3]
    host3, soil3, bodies3 = _setup(2, sand[:2], device=device)
    c3 = HostSoilCoupling(host3, soil3, [0, 1], bodies3)
    t = time.perf_counter()
    move_to_tile(host3, c3, 0, sand[2], 0.14)
    same_s = time.perf_counter() - t
    print(f"reset onto another tile, 2 worlds: same layout (sand) {same_s * 1e3:.1f} ms, another rock layout "
          f"(mixed_rocks, Newton model rebuilt) {move_s * 1e3:.0f} ms, vs one coupled control step {step_s * 1e3:.0f} ms: "
          f"{same_s / step_s:.2f}x and {move_s / step_s:.2f}x a control step (voxel {VOXEL} m, CPU; no target)")
    return {"retile_same_layout_ms": same_s * 1e3, "retile_rebuild_ms": move_s * 1e3, "control_step_2worlds_ms": step_s * 1e3,
            "retile_rebuild_over_step": move_s / step_s, "retile_same_over_step": same_s / step_s,
            "coupled_tick_ms": c * 1e3, "bare_mpm_step_ms": b * 1e3, "outside_solver_ms": outside * 1e3,
            "coupling_overhead": overhead,
            "batch4_ms": float(np.median(tb) * 1e3), "sequential4_ms": float(np.median(ts) * 1e3),
            "sequential_over_batched": float(ratio), "pass": overhead <= 0.10}


if __name__ == "__main__":
    main()
