"""The one factory of the ground under a batch of environments (shared by evaluation and training):
the MuJoCo host with each environment's tile, and for a soil backend the material worlds and their
coupling, all from one SoilConfig (soil/config.py)."""

from __future__ import annotations

from softtrack.host.mujoco_host import MujocoHost
from softtrack.soil.config import SoilConfig
from softtrack.terrain.geometry import bed_for_depth


def world_spec(tile, bed):
    from softtrack.soil.backend import WorldSpec

    return WorldSpec(origin_xy=tile.origin, strips=tile.strips, rocks=tile.rocks, bed=bed)


def check_host(soil: SoilConfig, host: str) -> None:
    """Refuse a host that cannot carry this ground (before anything is written)."""
    if host == "mjwarp" and soil.backend != "rigid":
        from softtrack.soil.config import SoilConfigError

        raise SoilConfigError("--host mjwarp runs flat rigid ground only (--soil rigid): the soil tiles need "
                              "per-environment geometry, which one MuJoCo Warp model cannot hold")


def build_world(soil: SoilConfig, families: list[str], placer, host_threads: int = 1, record: bool = False,
                drive=None, host: str = "mujoco"):
    """(host, coupling) for environments of these terrain families (one per environment).

    ``rigid``: flat rigid ground everywhere, no tiles and no coupling (None). A soil backend: the host
    with each environment's tile (open pits, rigid strips and rocks), the material worlds of the
    soil tiles (surrogate or Newton MPM) and their coupling; coupling is None when no environment
    stands on a soil tile. ``record`` keeps the coupling's per-tick foot trace. ``drive``: the
    teacher's PD drive (robot.Drive; None: the report's). ``host``: `mujoco` (the CPU host) or
    `mjwarp` (MuJoCo Warp on ``soil.device``; flat rigid ground only)."""
    from softtrack.host.scene import SceneConfig

    check_host(soil, host)
    if host == "mjwarp":
        from softtrack.host.mjwarp_host import MjWarpHost

        return MjWarpHost(len(families), SceneConfig(drive=drive), device=soil.device), None
    if soil.backend == "rigid":
        return MujocoHost(len(families), SceneConfig(drive=drive), threads=host_threads), None
    from softtrack.soil.coupling import HostSoilCoupling, collider_bodies_from_mujoco
    from softtrack.terrain.rigid import rigid_boxes

    bed = bed_for_depth(soil.depth)
    tiles = [placer.assign(e, f) for e, f in enumerate(families)]
    # enough terrain slots for any tile of these families: a reset may move an environment to any of them
    slots = max(len(rigid_boxes(t.origin, t.strips, t.rocks, bed))
                for f in set(families) for t in placer.terrain.tiles_of(f))
    host = MujocoHost(len(families), SceneConfig(terrain_slots=slots, drive=drive),
                      rigid_parts=[rigid_boxes(t.origin, t.strips, t.rocks, bed) for t in tiles],
                      threads=host_threads, tile_keys=[t.index for t in tiles])
    soil_envs = [e for e, t in enumerate(tiles) if any(s.material in ("sand", "mud") for s in t.strips)]
    if not soil_envs:
        return host, None
    bodies = collider_bodies_from_mujoco(host.model)
    worlds = [world_spec(tiles[e], bed) for e in soil_envs]
    if soil.backend == "surrogate":
        from softtrack.soil.surrogate import SurrogateSoil

        material = SurrogateSoil(worlds, bodies, soil.surrogate, dt=host.dt, device=soil.device)
    else:
        from softtrack.soil.mpm import make_mpm_soil

        material = make_mpm_soil(worlds, bodies, soil.mpm, dt=host.dt, device=soil.device)
    coupling = HostSoilCoupling(host, material, soil_envs, bodies, collider_mass=soil.mpm.collider_mass, record=record)
    coupling.corridor_m = soil.corridor_m if soil.backend == "mpm" else 0.0
    host.on_tick = coupling
    return host, coupling


def set_host_tile(host, env: int, tile, bed) -> bool:
    """Give environment ``env`` the tile's rigid geometry on the host; True if it moved."""
    from softtrack.terrain.rigid import rigid_boxes

    if host.tile_keys[env] == tile.index:
        return False
    host.set_tile(env, tile.index, rigid_boxes(tile.origin, tile.strips, tile.rocks, bed))
    return True


def corridor_spec(tile, bed, path_xy, margin: float):
    """The tile's material world cut to a corridor: the bounding box of ``path_xy`` (world frame, the
    placed reference root path) grown by ``margin`` (m), inside the patch. None when the corridor holds
    no soil (then the whole patch is kept)."""
    import numpy as np

    from softtrack.soil.backend import WorldSpec
    from softtrack.terrain.geometry import PATCH_X, PATCH_Y, Strip

    local = np.asarray(path_xy, float) - np.asarray(tile.origin, float)
    x_lo, x_hi = max(PATCH_X[0], local[:, 0].min() - margin), min(PATCH_X[1], local[:, 0].max() + margin)
    y_lo, y_hi = max(PATCH_Y[0], local[:, 1].min() - margin), min(PATCH_Y[1], local[:, 1].max() + margin)
    strips = tuple(Strip(s.material, max(s.x0, x_lo), min(s.x1, x_hi)) for s in tile.strips
                   if min(s.x1, x_hi) > max(s.x0, x_lo))
    if y_hi <= y_lo or not any(s.material in ("sand", "mud") for s in strips):
        return None
    return WorldSpec(origin_xy=tile.origin, strips=strips, rocks=tile.rocks, bed=bed, patch_x=(x_lo, x_hi),
                     patch_y=(y_lo, y_hi))


def move_to_tile(host, coupling, env: int, tile, depth: float, path_xy=None) -> None:
    """Before a reset: environment ``env`` takes ``tile``'s rigid geometry on the host and, with a soil
    backend, its material world is moved there and reset (isolation of the other worlds checked).
    On a host without tile geometry (rigid ground everywhere) only the coupling state is reset.
    With a corridor (``coupling.corridor_m`` > 0, MPM) the world is cut to the corridor around
    ``path_xy``, the placed reference root path (world frame), at every reset."""
    bed = bed_for_depth(depth)
    moved = host.has_tiles and set_host_tile(host, env, tile, bed)
    if coupling is not None:
        spec = world_spec(tile, bed) if moved else None
        if getattr(coupling, "corridor_m", 0.0) > 0 and path_xy is not None:
            spec = corridor_spec(tile, bed, path_xy, coupling.corridor_m) or world_spec(tile, bed)
        coupling.reset(env, spec)
