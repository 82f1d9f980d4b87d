"""Figures (matplotlib, Agg): tracked versus reference pelvis path and height."""

from __future__ import annotations

from pathlib import Path

import matplotlib

from softtrack.provenance import save_figure

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def pelvis_tracking_figure(tasks, traces, path: Path) -> Path:
    n = len(tasks)
    fig, axes = plt.subplots(2, n, figsize=(4.2 * n, 7.0), squeeze=False)
    for k, (task, tr) in enumerate(zip(tasks, traces)):
        t, root, ref, ep = np.array(tr.t), np.array(tr.root), np.array(tr.ref_root), np.array(tr.episode)
        ax = axes[0, k]
        for e in np.unique(ep):
            m = ep == e
            ax.plot(ref[m, 0], ref[m, 1], "k--", lw=1, label="reference" if e == 0 else None)
            ax.plot(root[m, 0], root[m, 1], lw=1.5, label=f"robot, episode {e}")
        ax.set_title(f"{task.family} / {task.clip.name}", fontsize=10)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.axis("equal")
        ax.legend(fontsize=7)
        ax = axes[1, k]
        ax.plot(t, ref[:, 2], "k--", lw=1, label="reference")
        ax.plot(t, root[:, 2], lw=1.5, label="robot")
        for tb in t[1:][np.diff(ep) != 0]:
            ax.axvline(tb, color="0.6", lw=0.8, ls=":")
        ax.set_xlabel("robot time (s); dotted: reset")
        ax.set_ylabel("pelvis height (m)")
        ax.legend(fontsize=7)
    fig.suptitle("Pelvis: tracked vs reference (path from above, height over time)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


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
    axes[0].set_ylabel("sole below z = 0 (cm; < 0: in the air)")
    axes[1].set_ylabel("material force (N)")
    axes[1].set_xlabel("time (s)")
    axes[0].legend(fontsize=8)
    axes[0].set_title(title, fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path
