"""Figures (matplotlib, Agg): tracked versus reference pelvis path and height; foot sinkage and force."""

from __future__ import annotations

from pathlib import Path

import matplotlib

from softtrack.provenance import save_figure

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def pelvis_tracking_figures(tasks, traces, receipts, terrain, episodes, out_dir: Path, stem: str) -> dict[str, Path]:
    """One figure per family (a column per clip): the pelvis path from above in the tile's own frame,
    drawn over the tile (apron, soil strips, rocks), each episode in the frame of the tile it ran on,
    and the pelvis height over time; resets dotted, failures marked with a red cross and criterion.
    ``receipts``: the placer's receipts (one per episode, in order per environment); ``episodes``:
    episodes.jsonl records (how each episode ended)."""
    from softtrack.report.terrain_figures import draw_tile

    out = {}
    families = list(dict.fromkeys(t.family for t in tasks))
    for fam in families:
        idx = [e for e, t in enumerate(tasks) if t.family == fam]
        fig, axes = plt.subplots(2, len(idx), figsize=(4.6 * len(idx), 8.2), squeeze=False,
                                 gridspec_kw={"height_ratios": [1.6, 1]})
        for col, e in enumerate(idx):
            task, tr = tasks[e], traces[e]
            t, root, ref, ep = np.array(tr.t), np.array(tr.root), np.array(tr.ref_root), np.array(tr.episode)
            mine = [r for r in receipts if r["env"] == e]
            ends = {r["episode"]: r for r in episodes if r["family"] == fam and r["clip"] == task.clip.name}
            ax = axes[0, col]
            if mine:
                draw_tile(ax, terrain.tiles[mine[0]["tile"]], labels=col == 0)
            for k in np.unique(ep):
                m = ep == k
                origin = np.array(terrain.tiles[mine[k]["tile"]].origin) if k < len(mine) else np.zeros(2)
                lr, lf = root[m, :2] - origin, ref[m, :2] - origin
                ax.plot(lf[:, 0], lf[:, 1], "k--", lw=0.9, label="reference" if k == 0 and col == 0 else None)
                ax.plot(lr[:, 0], lr[:, 1], lw=1.6, color=f"C{k % 10}", label=f"robot, episode {k}")
                ax.plot(*lr[0], "o", color=f"C{k % 10}", ms=4)
                end = ends.get(int(k))
                if end and end["end"] == "failure":
                    ax.plot(*lr[-1], "x", color="red", ms=9, mew=2)
                    ax.annotate(", ".join(end["criteria"]), lr[-1], fontsize=7, color="red",
                                xytext=(4, 4), textcoords="offset points")
            from softtrack.terrain.geometry import PATCH_X, PATCH_Y

            xs = [PATCH_X[0], PATCH_X[1]] + [ln.get_xdata().min() for ln in ax.lines] + \
                [ln.get_xdata().max() for ln in ax.lines]
            ys = [PATCH_Y[0], PATCH_Y[1]] + [ln.get_ydata().min() for ln in ax.lines] + \
                [ln.get_ydata().max() for ln in ax.lines]
            ax.set_xlim(min(xs) - 0.4, max(xs) + 0.4)  # the patch and the paths, not the whole 10 m tile
            ax.set_ylim(min(ys) - 0.4, max(ys) + 0.4)
            ax.set_title(f"{fam} / {task.clip.name}", fontsize=10)
            ax.set_xlabel("tile x (m)")
            ax.set_ylabel("tile y (m)")
            ax.set_aspect("equal")
            ax.legend(fontsize=7, loc="upper left")
            ax = axes[1, col]
            ax.plot(t, ref[:, 2], "k--", lw=1, label="reference")
            ax.plot(t, root[:, 2], lw=1.5, label="robot")
            for k, tb in enumerate(t[1:][np.diff(ep) != 0]):
                end = ends.get(k)
                failed = bool(end and end["end"] == "failure")
                ax.axvline(tb, color="red" if failed else "0.6", lw=0.9, ls="-" if failed else ":")
            ax.set_xlabel("robot time (s); red line: failure and reset, dotted: other reset")
            ax.set_ylabel("pelvis height (m)")
            ax.legend(fontsize=7)
        fig.suptitle(f"{fam}: pelvis path from above (tile frame) and height over time", fontsize=11)
        fig.tight_layout()
        path = Path(out_dir) / f"{stem}_{fam}.png"
        save_figure(fig, path, dpi=90)
        plt.close(fig)
        out[fam] = path
    return out


def soil_segment_figure(trace: dict, path: Path, title: str) -> Path:
    """Foot sinkage (below the initial surface z = 0) and material force on the feet over time."""
    t = np.array(trace["t"])
    force = np.array(trace["foot_force_n"])[:, 0]  # first soil environment: (T, 2 feet)
    sole = np.array(trace["sole_z_m"])[:, 0]
    fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for k, side in enumerate(("left", "right")):
        axes[0].plot(t, -sole[:, k] * 100, label=f"{side} foot")
        axes[1].plot(t, force[:, k], label=f"{side} foot")
    axes[0].axhline(0, color="0.5", lw=0.8)
    axes[0].set_ylabel("sinkage (cm below the surface;\n< 0: sole in the air)")
    axes[1].set_ylabel("material force on the foot (N)")
    axes[1].set_xlabel("time (s)")
    axes[0].legend(fontsize=8)
    axes[0].set_title(title, fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path
