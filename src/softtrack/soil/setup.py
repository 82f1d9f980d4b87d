"""Host and soil for a batch of environments on their tiles (shared by evaluation and training).

``cfg`` needs the fields ``depth``, ``soil``, ``voxel``, ``mpm``, ``surrogate`` and ``host_threads``
(EvaluateConfig and the training EnvConfig both have them).
"""

from __future__ import annotations

from softtrack.terrain.geometry import bed_for_depth


def world_spec(tile, bed):
    from softtrack.soil.backend import WorldSpec

    return WorldSpec(origin_xy=tile.origin, strips=tile.strips, rocks=tile.rocks, bed=bed)


def build_soil(cfg, tasks, placer, record: bool = False):
    """Host with each environment's tile (open pits), MPM worlds for the soil tiles, and their coupling."""
    from dataclasses import replace

    from softtrack.host.mujoco_host import MujocoHost
    from softtrack.host.scene import SceneConfig
    from softtrack.soil.coupling import HostSoilCoupling, collider_bodies_from_mujoco
    from softtrack.soil.mpm import MPMSoil
    from softtrack.terrain.rigid import rigid_boxes

    bed = bed_for_depth(cfg.depth)
    tiles = [placer.assign(e, t.family) for e, t in enumerate(tasks)]
    # enough terrain slots for any tile of these families: a reset may move an environment to any of them
    slots = max(len(rigid_boxes(t.origin, t.strips, t.rocks, bed))
                for f in {t.family for t in tasks} for t in placer.terrain.tiles_of(f))
    host = MujocoHost(len(tasks), SceneConfig(terrain_slots=slots),
                      rigid_parts=[rigid_boxes(t.origin, t.strips, t.rocks, bed) for t in tiles],
                      threads=cfg.host_threads, tile_keys=[t.index for t in tiles])
    soil_envs = [e for e, t in enumerate(tiles) if any(s.material in ("sand", "mud") for s in t.strips)]
    if not soil_envs:
        return host, None
    bodies = collider_bodies_from_mujoco(host.model)
    worlds = [world_spec(tiles[e], bed) for e in soil_envs]
    if cfg.soil == "surrogate":
        from softtrack.soil.surrogate import SurrogateSoil

        soil = SurrogateSoil(worlds, bodies, cfg.surrogate, dt=host.dt)
    else:
        soil = MPMSoil(worlds, bodies, replace(cfg.mpm, voxel=cfg.voxel), dt=host.dt)
    coupling = HostSoilCoupling(host, soil, soil_envs, bodies, collider_mass=cfg.mpm.collider_mass, record=record)
    host.on_tick = coupling
    return host, coupling


def set_host_tile(host, env: int, tile, bed) -> bool:
    """Give environment ``env`` the tile's rigid geometry on the host; True if it moved."""
    from softtrack.terrain.rigid import rigid_boxes

    if host.tile_keys[env] == tile.index:
        return False
    host.set_tile(env, tile.index, rigid_boxes(tile.origin, tile.strips, tile.rocks, bed))
    return True


def move_to_tile(host, coupling, env: int, tile, depth: float) -> None:
    """Before a reset: environment ``env`` takes ``tile``'s rigid geometry on the host and, with a soil
    backend, its material world is moved there and reset (isolation of the other worlds checked).
    On a host without tile geometry (rigid ground everywhere) only the coupling state is reset."""
    bed = bed_for_depth(depth)
    moved = host.has_tiles and set_host_tile(host, env, tile, bed)
    if coupling is not None:
        coupling.reset(env, world_spec(tile, bed) if moved else None)
