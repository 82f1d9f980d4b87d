"""`softtrack probe effective-mass`: articulated vertical effective mass at each ankle-roll link.

Over sampled states of the development clips (reference poses put into MuJoCo), the mass a
vertical force at the link's COM meets, 1 / (J_z M^-1 J_z^T), against the isolated link's
0.608 kg (report section 12.6 found medians of 4.25-4.77 kg in its native engine). No
contacts, drives or simultaneous forces are included, as in the report's audit.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from softtrack.provenance import save_figure

LINKS = ("left_ankle_roll_link", "right_ankle_roll_link")


@dataclass(frozen=True)
class EffectiveMassConfig:
    """Articulated vertical effective mass at the ankle-roll links over dev-clip states."""
    clips: tuple[str, ...] = ("dev",)
    """Clips whose reference poses are sampled: window sets (dev, train, reserved), SET:WINDOW or npz paths."""
    samples_per_clip: int = 50
    """Frames sampled per clip, without repeats (every frame of a shorter clip)."""
    seed: int = 0
    """Seed of the frame sampling."""
    out: Path = Path("runs/probe-effective-mass")
    """Run directory: effective_mass.json, effective_mass.png and the receipt."""
    force: bool = False
    """Replace a finished run in --out (otherwise refused)."""


def run_effective_mass(cfg: EffectiveMassConfig) -> dict:
    import mujoco

    from softtrack.env.reference import reference_state
    from softtrack.host.mujoco_host import MujocoHost
    from softtrack.motion.library import resolve_clips
    from softtrack.provenance import RunDir, write_json
    from softtrack.soil.coupling import articulated_vertical_effective_mass

    clips = resolve_clips(cfg.clips)
    run = RunDir(cfg.out, "probe effective-mass", cfg)
    host = MujocoHost(1)
    m, d = host.model, host.datas[0]
    rng = np.random.default_rng(cfg.seed)
    per_link = {name: [] for name in LINKS}
    for clip in clips:
        frames = np.sort(rng.choice(clip.num_frames, size=min(cfg.samples_per_clip, clip.num_frames), replace=False))
        for f in frames:
            host.reset([0], reference_state(clip, int(f)))
            mujoco.mj_forward(m, d)
            for name in LINKS:
                per_link[name].append(articulated_vertical_effective_mass(m, d, m.body(name).id))
    nominal = {name: float(m.body_mass[m.body(name).id]) for name in LINKS}
    result = {"probe": "effective-mass", "clips": [c.name for c in clips], "nominal_mass_kg": nominal,
              "links": {name: {"median_kg": float(np.median(v)), "p10_kg": float(np.percentile(v, 10)),
                               "p90_kg": float(np.percentile(v, 90)), "samples": len(v),
                               "ratio_to_nominal": float(np.median(v) / nominal[name]), "values_kg": v}
                        for name, v in per_link.items()},
              "report_medians_kg": [4.25, 4.77]}
    write_json(cfg.out / "effective_mass.json", result)
    _figure(per_link, nominal, cfg.out / "effective_mass.png")
    run.finish("ok")
    return result


def _figure(per_link, nominal, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, v in per_link.items():
        ax.hist(v, bins=30, alpha=0.6, label=f"{name} (median {np.median(v):.2f} kg)")
    ax.axvline(list(nominal.values())[0], color="k", ls="--", label=f"isolated link {list(nominal.values())[0]:.3f} kg")
    ax.axvspan(4.25, 4.77, color="tab:red", alpha=0.15, label="report medians 4.25-4.77 kg")
    ax.set_xlabel("articulated vertical effective mass at the ankle-roll COM (kg)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path
