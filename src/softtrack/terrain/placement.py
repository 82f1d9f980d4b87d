"""Placement of robot and reference on a tile at reset (report section 8).

An environment receives a free tile of its family (never shared by two active robots). A
two-second lookahead of the reference root path chooses the XY translation that favours,
in this order, total soil occupancy, uninterrupted initial soil occupancy, and tile margin,
among candidates that keep a 0.30 m clearance from the tile's walkable bounds (interior)
and from every rock: up to 100 random proposals per patch plus deterministic ones. If none
is safe, the start-pad fallback is used. Robot and reference move by the same XY; direction,
Z, timing and velocity are kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from softtrack.errors import InputError
from softtrack.terrain.geometry import PATCH_X, PATCH_Y, WALKABLE_HI, WALKABLE_LO
from softtrack.terrain.map import TerrainMap, Tile

START_PAD_XY = (-1.0, 0.5)  # local: on the rigid apron before the patch, centred on it in y


@dataclass(frozen=True)
class PlacementConfig:
    lookahead_s: float = 2.0
    """Reference-path window used to score a placement."""
    clearance_m: float = 0.30
    """Interior (tile bounds) and rock clearance every path sample must keep."""
    random_proposals: int = 100
    """Random candidates per patch, besides the deterministic ones."""


class NoFreeTileError(InputError):
    pass


class TileAllocator:
    """Exclusive tiles per family: an active robot's tile is never handed to another.

    ``own`` (per-environment streams): environment -> the tiles it alone may draw from, so that no
    environment's draw depends on which tiles the others hold (environments split over processes); the
    sets are disjoint except between twins, which share one (each twin its own simulation of the tile)."""

    def __init__(self, terrain: TerrainMap, own: dict[int, list[int]] | None = None):
        self.terrain = terrain
        self.own = own
        self.held: dict[int, int] = {}  # env -> tile index

    def acquire(self, env: int, family: str, rng: np.random.Generator) -> Tile:
        self.release(env)
        busy = set(self.held.values()) if self.own is None else set()  # own sets: exclusive by construction
        free = [t for t in self.terrain.tiles_of(family) if t.index not in busy
                and (self.own is None or t.index in self.own[env])]
        if not free:
            raise NoFreeTileError(f"no free {family} tile: {len(self.terrain.tiles_of(family))} tiles, all held")
        tile = free[int(rng.integers(len(free)))]
        self.held[env] = tile.index
        return tile

    def release(self, env: int) -> None:
        self.held.pop(env, None)


def soil_mask(tile: Tile, local_xy: np.ndarray) -> np.ndarray:
    """Which points lie on sand or mud (not on a rigid strip, apron or rock)."""
    inside_y = (local_xy[..., 1] >= PATCH_Y[0]) & (local_xy[..., 1] <= PATCH_Y[1])
    x = local_xy[..., 0]
    soil = [s for s in tile.strips if s.material in ("sand", "mud")]
    if not soil:
        return np.zeros(local_xy.shape[:-1], bool)
    # soil strips are adjacent: test runs of consecutive soil strips as one interval
    on = np.zeros(local_xy.shape[:-1], bool)
    runs, cur = [], None
    for s in tile.strips:
        if s.material in ("sand", "mud"):
            cur = [cur[0], s.x1] if cur else [s.x0, s.x1]
        elif cur:
            runs.append(cur)
            cur = None
    if cur:
        runs.append(cur)
    for x0, x1 in runs:
        on |= (x >= x0) & (x <= x1)
    on &= inside_y
    for r in tile.rocks:
        on &= ~r.contains_xy(local_xy)
    return on


def walkable_margin(starts: np.ndarray, rel: np.ndarray) -> np.ndarray:
    """Min distance of each candidate path to the walkable bounds, exactly, from the path's extremes."""
    lo, hi = np.array(WALKABLE_LO), np.array(WALKABLE_HI)
    return np.minimum(starts + rel.min(axis=0) - lo, hi - starts - rel.max(axis=0)).min(axis=-1)


def rock_clearance(tile: Tile, starts: np.ndarray, rel: np.ndarray, needed: float) -> np.ndarray:
    """Min planar distance of each candidate path (start + rel) to any rock footprint, all rocks at once."""
    if not tile.rocks:
        return np.full(len(starts), np.inf)
    r = np.array([[k.cx, k.cy, k.hx, k.hy] for k in tile.rocks])  # (R, 4)
    px = starts[:, None, 0:1] + rel[None, :, 0:1]  # (C, K, 1)
    py = starts[:, None, 1:2] + rel[None, :, 1:2]
    dx = np.maximum(np.abs(px - r[:, 0]) - r[:, 2], 0.0)  # (C, K, R)
    dy = np.maximum(np.abs(py - r[:, 1]) - r[:, 3], 0.0)
    return np.sqrt((dx * dx + dy * dy).min(axis=(1, 2)))


def rock_clear(tile: Tile, starts: np.ndarray, rel: np.ndarray, needed: float, stride: int = 5) -> np.ndarray:
    """Exactly whether each candidate path keeps ``needed`` from every rock, computed cheaply.

    The clearance over a subsampled path bounds the full one from both sides: it is never
    smaller than the full clearance, and (distance is 1-Lipschitz) at most ``delta`` larger,
    where delta is the farthest any full-resolution sample lies from the subsample. Only
    candidates inside that band are measured at full resolution.
    """
    if not tile.rocks:
        return np.ones(len(starts), bool)
    keep = np.unique(np.r_[np.arange(0, len(rel), stride), len(rel) - 1])
    sub = rel[keep]
    nearest = np.abs(np.arange(len(rel))[:, None] - keep[None]).argmin(axis=1)
    delta = float(np.linalg.norm(rel - sub[np.searchsorted(keep, keep[nearest])], axis=1).max())
    coarse = rock_clearance(tile, starts, sub, needed + delta)
    ok = coarse - delta >= needed
    unsure = np.flatnonzero(~ok & (coarse >= needed))
    if len(unsure):
        ok[unsure] = rock_clearance(tile, starts[unsure], rel, needed) >= needed
    return ok


def _initial_run(on: np.ndarray) -> np.ndarray:
    """Number of consecutive on-soil samples from the start, per candidate."""
    off = ~on
    return np.where(off.any(axis=-1), off.argmax(axis=-1), on.shape[-1])


def candidate_starts(tile: Tile, rel: np.ndarray, rng: np.random.Generator, cfg: PlacementConfig) -> tuple[np.ndarray, int]:
    """Local start points: deterministic candidates first, then random proposals over the patch."""
    px, py = PATCH_X, PATCH_Y
    det = []
    if any(s.material in ("sand", "mud") for s in tile.strips):
        centre = np.array([(px[0] + px[1]) / 2, (py[0] + py[1]) / 2])
        det += [centre, centre - rel.mean(axis=0), centre - rel[len(rel) // 2]]
        c = cfg.clearance_m
        det += [np.array([x, y]) for x in (px[0] + c, px[1] - c) for y in (py[0] + c, py[1] - c)]
        rand = np.stack([rng.uniform(*px, cfg.random_proposals), rng.uniform(*py, cfg.random_proposals)], axis=1)
    else:  # ground: its own valid placement, centred on the walkable area, or the start pad
        walk_c = (np.array(WALKABLE_LO) + np.array(WALKABLE_HI)) / 2
        det += [walk_c - rel.mean(axis=0), np.array(START_PAD_XY)]
        rand = np.zeros((0, 2))
    return np.concatenate([np.stack(det), rand]), len(det)


def score(tile: Tile, start: np.ndarray, rel: np.ndarray) -> dict:
    loc = (start + rel)[None]
    on = soil_mask(tile, loc)
    return {"soil_occupancy": float(on.mean()), "initial_soil_samples": int(_initial_run(on)[0]),
            "tile_margin_m": float(walkable_margin(start[None], rel)[0]),
            "rock_clearance_m": float(rock_clearance(tile, start[None], rel, np.inf)[0]) if tile.rocks else None}


def _evaluate(tile, starts, rel, cfg):
    margin = walkable_margin(starts, rel)
    ok = margin >= cfg.clearance_m
    ok[ok] = rock_clear(tile, starts[ok], rel, cfg.clearance_m)
    idx = np.flatnonzero(ok)
    on = soil_mask(tile, starts[idx, None, :] + rel[None])
    return idx, on.mean(axis=-1), _initial_run(on), margin[idx]


def place(tile: Tile, path_xy: np.ndarray, rng: np.random.Generator, cfg: PlacementConfig = PlacementConfig()) -> dict:
    """Choose the XY translation for a reference root path (K, 2) given in world coordinates.

    The deterministic candidates are scored first; the random proposals only if none of those
    has the path wholly on soil from its first sample (then only the tile margin could still
    improve: "up to" 100 proposals).
    """
    path_xy = np.asarray(path_xy, float)
    rel = path_xy - path_xy[0]  # path relative to its start
    starts, n_det = candidate_starts(tile, rel, rng, cfg)
    K = len(rel)
    bounds = sorted({0, n_det, len(starts)})
    best, best_key, safe, tried = None, None, 0, 0
    can_reach_full = bool(soil_mask(tile, np.array([[(PATCH_X[0] + PATCH_X[1]) / 2, 0.5]])).any()) or tile.rocks
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        idx, occ, run, margin = _evaluate(tile, starts[lo:hi], rel, cfg)
        tried = hi
        safe += len(idx)
        if len(idx):
            k = np.lexsort((margin, run, occ))[-1]  # last key is primary
            key = (occ[k], run[k], margin[k])
            if best_key is None or key > best_key:
                best, best_key = lo + idx[k], key
        if best_key is not None and (best_key[0] == 1.0 and best_key[1] == K or not can_reach_full):
            break
    fallback = best is None
    start = np.array(START_PAD_XY) if fallback else starts[best]
    translation = tile.origin + start - path_xy[0]
    return {"tile": int(tile.index), "family": tile.name, "translation_xy": translation.tolist(),
            "start_local_xy": start.tolist(), "fallback": bool(fallback), "candidates_scored": int(tried),
            "candidates_available": int(len(starts)), "safe_candidates": int(safe), "deterministic_candidates": n_det,
            "lookahead_samples": int(K), **score(tile, start, rel)}


def lookahead_path(root_xy: np.ndarray, start_frame: int, fps: float, cfg: PlacementConfig = PlacementConfig()) -> np.ndarray:
    n = int(round(cfg.lookahead_s * fps))
    return root_xy[start_frame:start_frame + n + 1]


def own_tiles(terrain: TerrainMap, families: list[str], envs) -> dict[int, list[int]]:
    """Per-stream tile sets: the k-th of the n_f streams of family f (over all ``families``, every
    process's) owns tiles k, k + n_f, k + 2 n_f, ... of that family; keyed by local environment index
    (``envs``: the stream of each of this process's environments: its global index, or its twin pair's)."""
    out = {}
    for local, e in enumerate(envs):
        f = families[e]
        k, n_f = families[:e].count(f), families.count(f)
        out[local] = [t.index for t in terrain.tiles_of(f)[k::n_f]]
    return out


PLACEMENT_STREAM = 0x706C616365  # "place": the placement streams of keyed environments


class Placer:
    """Tile allocation + placement for a batch of environments, with receipts."""

    def __init__(self, terrain: TerrainMap, cfg: PlacementConfig = PlacementConfig(), seed: int = 0,
                 streams: tuple[list[str], list[int]] | None = None, keys: list[tuple[int, ...]] | None = None):
        """Every reset (``__call__``) draws a free tile of the environment's family (section 8);
        ``assign`` draws one ahead of the first reset (to build host geometry and material worlds),
        which that first reset then uses. ``streams`` (every stream's family, the stream of each of
        this process's environments): per-environment random streams and tile sets instead of one
        shared stream and pool (``--env.streams per-env`` or ``twins``). ``keys`` (evaluation): each environment's
        stream key (its family and clip, ``EnvTask.stream_key``); its draws then come from a stream of (seed, key,
        episode), restarted at every episode by ``begin_episode``, whatever other environments run."""
        self.terrain = terrain
        self.cfg = cfg
        self.allocator = TileAllocator(terrain, None if streams is None else own_tiles(terrain, *streams))
        self.rng = np.random.default_rng(seed)
        self.env_rngs = None if streams is None else [np.random.default_rng([seed, e, 1]) for e in streams[1]]
        self.seed, self.keys = int(seed), keys
        if keys is not None:
            self.env_rngs = [self._episode_rng(e, 0) for e in range(len(keys))]
        self.receipts: list[dict] = []
        self.tile_of: dict[int, Tile] = {}
        self._assigned: set[int] = set()  # environments whose next reset uses the tile assign() drew

    def _episode_rng(self, env: int, episode: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, PLACEMENT_STREAM, *self.keys[env], int(episode)])

    def begin_episode(self, env: int, episode: int) -> None:
        """Environment ``env`` starts episode ``episode``: its placement draws restart from (seed, key, episode)
        (episode 0's stream is the one its first tile was assigned from)."""
        if self.keys is not None and episode > 0:
            self.env_rngs[env] = self._episode_rng(env, episode)

    def rng_of(self, env: int) -> np.random.Generator:
        return self.rng if self.env_rngs is None else self.env_rngs[env]

    def snapshot(self) -> dict:
        return {"rng": self.rng.bit_generator.state, "held": dict(self.allocator.held),
                "env_rngs": None if self.env_rngs is None else [r.bit_generator.state for r in self.env_rngs],
                "tile_of": {e: t.index for e, t in self.tile_of.items()}, "receipts": list(self.receipts),
                "assigned": sorted(self._assigned)}

    def restore(self, snap: dict) -> None:
        by_index = {t.index: t for t in self.terrain.tiles}
        self.rng.bit_generator.state = snap["rng"]
        for r, st in zip(self.env_rngs or (), snap.get("env_rngs") or ()):
            r.bit_generator.state = st
        self.allocator.held = dict(snap["held"])
        self.tile_of = {int(e): by_index[i] for e, i in snap["tile_of"].items()}
        self.receipts = list(snap["receipts"])
        self._assigned = set(snap.get("assigned", ()))

    def assign(self, env: int, family: str) -> Tile:
        """Draw the environment's tile for its next reset (a free tile of its family)."""
        tile = self.allocator.acquire(env, family, self.rng_of(env))
        self.tile_of[env] = tile
        self._assigned.add(env)
        return tile

    def __call__(self, env: int, family: str, root_xy: np.ndarray, start_frame: int, fps: float) -> tuple[np.ndarray, Tile, dict]:
        """A reset: a free tile (the one ``assign`` drew, if any), then the placement on it."""
        if env in self._assigned:
            self._assigned.discard(env)
            tile = self.tile_of[env]
        else:
            tile = self.tile_of[env] = self.allocator.acquire(env, family, self.rng_of(env))
        rec = place(tile, lookahead_path(root_xy, start_frame, fps, self.cfg), self.rng_of(env), self.cfg)
        rec = {"env": int(env), "start_frame": int(start_frame), **rec}
        self.receipts.append(rec)
        return np.array(rec["translation_xy"]), tile, rec
