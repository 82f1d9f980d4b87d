"""Terrain pictures: the whole map by family and level; one tile per family with a placed path."""

from __future__ import annotations

from pathlib import Path

import matplotlib

from softtrack.provenance import save_figure

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Patch, Rectangle  # noqa: E402

from softtrack.terrain.geometry import PATCH_Y, WALKABLE_HI, WALKABLE_LO  # noqa: E402

MATERIAL_COLOURS = {"ground": "#bdbdbd", "sand": "#e8c872", "mud": "#7a5230", "rock": "#4d4d4d"}


def _family_colours(terrain):
    names = sorted({t.name for t in terrain.tiles})
    cmap = plt.get_cmap("tab20", len(names))
    return {n: cmap(i) for i, n in enumerate(names)}


def map_figure(terrain, path: Path) -> Path:
    colours = _family_colours(terrain)
    fig, ax = plt.subplots(figsize=(11, 9))
    for t in terrain.tiles:
        lo = t.walkable_lo
        ax.add_patch(Rectangle(lo, 10, 10, facecolor=colours[t.name], edgecolor="k", lw=0.3))
        ax.text(lo[0] + 5, lo[1] + 5, str(t.level), ha="center", va="center", fontsize=6)
    span = (max(t.walkable_hi[0] for t in terrain.tiles), max(t.walkable_hi[1] for t in terrain.tiles))
    ax.set_xlim(0, span[0])
    ax.set_ylim(0, span[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"terrain map (seed {terrain.seed}): 16 x 16 tiles on a 10.5 m pitch; number = level")
    ax.legend(handles=[Patch(color=c, label=n) for n, c in colours.items()], fontsize=7, loc="upper left",
              bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path


def draw_tile(ax, tile, labels: bool = True) -> None:
    """A tile in its own frame: the walkable apron, the patch's strips by material, the rocks."""
    ax.add_patch(Rectangle(WALKABLE_LO, WALKABLE_HI[0] - WALKABLE_LO[0], WALKABLE_HI[1] - WALKABLE_LO[1],
                           facecolor="#f2f2f2", edgecolor="k", lw=1,
                           label="walkable tile (rigid apron z = 0)" if labels else None))
    seen = set()
    for s in tile.strips:
        lab = f"{s.material} strip" if labels and s.material not in seen else None
        seen.add(s.material)
        ax.add_patch(Rectangle((s.x0, PATCH_Y[0]), s.x1 - s.x0, PATCH_Y[1] - PATCH_Y[0],
                               facecolor=MATERIAL_COLOURS[s.material], edgecolor="k", lw=0.5, alpha=0.8, label=lab))
    for k, r in enumerate(tile.rocks):
        ax.add_patch(Rectangle((r.cx - r.hx, r.cy - r.hy), 2 * r.hx, 2 * r.hy, facecolor=MATERIAL_COLOURS["rock"],
                               label="rock" if labels and k == 0 else None))


def family_tile_figure(terrain, family: str, path: Path, seed: int = 0, clip=None) -> Path:
    from softtrack.terrain.placement import lookahead_path, place

    tile = terrain.tiles_of(family)[0]
    if clip is None:
        from softtrack.motion.library import window_set

        clip = window_set("dev")[0]
    rng = np.random.default_rng(seed)
    rec = place(tile, lookahead_path(clip.root_pos[:, :2], 0, clip.fps), rng)
    fig, ax = plt.subplots(figsize=(6.5, 6))
    draw_tile(ax, tile)
    local = clip.root_pos[:, :2] + np.array(rec["translation_xy"]) - tile.origin
    n = rec["lookahead_samples"]
    ax.plot(local[:, 0], local[:, 1], color="0.5", lw=0.8, ls="--", label="rest of the reference")
    ax.plot(local[:n, 0], local[:n, 1], color="tab:blue", lw=2, label="placed 2 s reference path")
    ax.plot(*local[0], "o", color="tab:blue")
    ax.set_xlim(WALKABLE_LO[0] - 0.5, WALKABLE_HI[0] + 0.5)
    ax.set_ylim(WALKABLE_LO[1] - 0.5, WALKABLE_HI[1] + 0.5)
    ax.set_aspect("equal")
    ax.set_title(f"{family}: tile {tile.index} (level {tile.level}); soil occupancy {rec['soil_occupancy']:.2f}"
                 + (", start-pad fallback" if rec["fallback"] else ""), fontsize=9)
    ax.set_xlabel("local x (m)")
    ax.set_ylabel("local y (m)")
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path
