"""Host and soil for a batch of environments on their tiles (shared by evaluation and training).

``cfg`` needs the fields ``depth``, ``soil``, ``voxel``, ``mpm``, ``surrogate`` and ``host_threads``
(EvaluateConfig and the training EnvConfig both have them).
"""

from __future__ import annotations

from softtrack.terrain.geometry import bed_for_depth


def build_soil(cfg, tasks, placer, record: bool = False):
    """Host with each environment's tile (open pits), MPM worlds for the soil tiles, and their coupling."""
    from dataclasses import replace

    from softtrack.coupling import HostSoilCoupling, collider_bodies_from_mujoco
    from softtrack.host.mujoco_host import MujocoHost
    from softtrack.soil.mpm import MPMSoil, WorldSpec
    from softtrack.terrain.rigid import rigid_boxes

    bed = bed_for_depth(cfg.depth)
    tiles = [placer.assign(e, t.family) for e, t in enumerate(tasks)]
    host = MujocoHost(len(tasks), rigid_parts=[rigid_boxes(t.origin, t.strips, t.rocks, bed) for t in tiles],
                      threads=cfg.host_threads)
    soil_envs = [e for e, t in enumerate(tiles) if any(s.material in ("sand", "mud") for s in t.strips)]
    if not soil_envs:
        return host, None
    bodies = collider_bodies_from_mujoco(host.model)
    worlds = [WorldSpec(origin_xy=tiles[e].origin, strips=tiles[e].strips, rocks=tiles[e].rocks, bed=bed)
              for e in soil_envs]
    if cfg.soil == "surrogate":
        from softtrack.soil.surrogate import SurrogateSoil

        soil = SurrogateSoil(worlds, bodies, cfg.surrogate, dt=host.dt)
    else:
        soil = MPMSoil(worlds, bodies, replace(cfg.mpm, voxel=cfg.voxel), dt=host.dt)
    coupling = HostSoilCoupling(host, soil, soil_envs, bodies, collider_mass=cfg.mpm.collider_mass, record=record)
    host.on_tick = coupling
    return host, coupling
