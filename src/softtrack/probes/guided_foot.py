"""`softtrack probe guided-foot`: the report's section 10.1 extraction probe.

Seven G1 left-foot capsules on an 18 kg vertical mass, rotation locked, a PD guide
(Kp 4000, Kd 160, gravity compensated) capped at 350 N. Each 1.5 s cycle loads for 0.75 s
(sole target at the bed floor), lifts for 0.5 s to a sole target of +0.10 m and holds for
0.25 s. Per cycle: release (material force < 5 N and sole above +0.02 m, held for 100 ms)
and when it happened, positive actuator work, peak material force, floor penetration.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from softtrack.probes.guided import GRAVITY, GuidedState, ProbeBed, guided_soil, left_foot_shapes, material_step
from softtrack.provenance import save_figure
from softtrack.soil.mpm import MPMConfig, cpu_profile


@dataclass(frozen=True)
class GuidedFootConfig:
    """Guided-foot extraction probe (report section 10.1)."""
    materials: tuple[Literal["sand", "mud"], ...] = ("sand", "mud")
    """Bed materials, sand and/or mud; each runs at every --depths."""
    depths: tuple[float, ...] = (0.02, 0.04, 0.14)
    """Bed depths (m, each in [0.02, 0.14]; section 10.1: 2, 4 and 14 cm)."""
    cycles: int = 2
    """Load/lift/hold cycles per case (section 10.1: two)."""
    mass_kg: float = 18.0
    """Guided vertical mass (kg) that carries the foot, also its collider mass in MPM (section 10.1: 18)."""
    kp: float = 4000.0
    """Guide stiffness (N/m) on the sole height error (section 10.1: 4000)."""
    kd: float = 160.0
    """Guide damping (N s/m) on the vertical velocity (section 10.1: 160)."""
    force_cap_n: float = 350.0
    """Limit (N) of the guide force, PD plus gravity compensation, both directions (section 10.1: 350)."""
    load_s: float = 0.75
    """Load phase of each cycle (s): the sole target is the bed floor (section 10.1: 0.75)."""
    lift_s: float = 0.5
    """Lift phase of each cycle (s): the sole target is --lift-target-m (section 10.1: 0.5)."""
    hold_s: float = 0.25
    """Hold phase that ends each cycle (s), the target still at --lift-target-m (section 10.1: 0.25)."""
    lift_target_m: float = 0.10
    """Sole target height (m) above the initial surface during lift and hold (section 10.1: +0.10)."""
    release_force_n: float = 5.0
    """Release test: material force on the foot below this (N) (section 10.1: 5)."""
    release_height_m: float = 0.02
    """Release test: sole above this height (m) over the initial surface (section 10.1: +0.02)."""
    release_hold_s: float = 0.10
    """Release test: both conditions held this long (s) after the lift starts (section 10.1: 100 ms)."""
    floor_tolerance_m: float = 0.01
    """Largest sole penetration (m) below the bed floor a cycle may show and still pass (section 10.1: 1 cm)."""
    dt: float = 0.005
    """Time step (s) of the guide and the cycle schedule; the MPM material always steps 0.005 s (guided_soil),
    so keep the default."""
    out: Path = Path("runs/probe-guided-foot")
    """Run directory: guided_foot.json, guided_foot.png and the receipt."""
    force: bool = False
    """Replace a finished run in --out (otherwise refused)."""
    mpm: MPMConfig = field(default_factory=lambda: cpu_profile(0.04))
    """Newton implicit-MPM settings (CPU profile); the voxel is --voxel (4 cm by default; the report used
    1 and 2 cm on a GPU)."""
    bed: ProbeBed = field(default_factory=ProbeBed)
    """The material bed (m, around the sole): --bed.x LO HI, --bed.y LO HI."""
    device: str = "cpu"
    """Warp device of the MPM soil: cpu, cuda or cuda:N (recorded in config.json and the receipt)."""


def run_case(cfg: GuidedFootConfig, material: str, depth: float) -> dict:
    shapes, sole_offset = left_foot_shapes()
    soil = guided_soil(material, depth, cfg.mpm, cfg.mass_kg, shapes, cfg.bed, cfg.device)
    st = GuidedState(pos=np.array([0.0, 0.0, 0.005 - sole_offset]), vel=np.zeros(3))
    F_mat = np.zeros(3)
    cycle_s = cfg.load_s + cfg.lift_s + cfg.hold_s
    n = int(round(cfg.cycles * cycle_s / cfg.dt))
    t_hist, sole_hist, f_hist, act_hist = [], [], [], []
    for k in range(n):
        t = k * cfg.dt
        phase = t % cycle_s
        target = -depth if phase < cfg.load_s else cfg.lift_target_m
        sole = st.pos[2] + sole_offset
        f_act = np.clip(cfg.kp * (target - sole) - cfg.kd * st.vel[2] + cfg.mass_kg * GRAVITY,
                        -cfg.force_cap_n, cfg.force_cap_n)
        acc = (f_act + F_mat[2]) / cfg.mass_kg - GRAVITY  # vertical guide: x, y held
        st.vel = np.array([0.0, 0.0, st.vel[2] + cfg.dt * acc])
        st.pos = st.pos + cfg.dt * st.vel
        F_mat = material_step(soil, st)
        t_hist.append(t + cfg.dt)
        sole_hist.append(st.pos[2] + sole_offset)
        f_hist.append(float(np.linalg.norm(F_mat)))
        act_hist.append(f_act * st.vel[2])
    t, sole, f, power = map(np.array, (t_hist, sole_hist, f_hist, act_hist))
    cycles = []
    for c in range(cfg.cycles):
        c0 = c * cycle_s
        lift0 = c0 + cfg.load_s
        sel = (t > c0) & (t <= c0 + cycle_s)
        after = (t > lift0) & sel
        ok = (f < cfg.release_force_n) & (sole > cfg.release_height_m)
        need = int(round(cfg.release_hold_s / cfg.dt))
        release_t = None
        run = 0
        for i in np.flatnonzero(after):
            run = run + 1 if ok[i] else 0
            if run >= need:
                release_t = float(t[i] - (need - 1) * cfg.dt - lift0)
                break
        pen = float(max(0.0, (-depth - sole[sel]).max()))
        cycles.append({"cycle": c, "released": release_t is not None, "release_after_lift_s": release_t,
                       "positive_actuator_work_j": float(np.sum(np.maximum(power[sel], 0.0)) * cfg.dt),
                       "peak_material_force_n": float(f[sel].max()),
                       "max_sinkage_m": float(max(0.0, -sole[sel].min())),
                       "floor_penetration_m": pen, "within_floor_tolerance": pen <= cfg.floor_tolerance_m})
    return {"material": material, "depth_m": depth, "voxel_m": cfg.mpm.voxel,
            "bed_m": {"x": list(cfg.bed.x), "y": list(cfg.bed.y)}, "particles": int(sum(soil.particle_counts)),
            "cycles": cycles,
            "finite": bool(np.isfinite(f).all() and soil.particles_finite()),
            "trace": {"t": t.tolist(), "sole_m": sole.tolist(), "material_force_n": f.tolist()},
            "soil": soil.describe()}


def run_guided_foot(cfg: GuidedFootConfig, progress=None) -> dict:
    from softtrack.probes.guided import run_material_depth_cases

    return run_material_depth_cases(cfg, "guided-foot", run_case, figure, progress)


def figure(cases, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for c in cases:
        lab = f"{c['material']} {c['depth_m'] * 100:.0f} cm"
        axes[0].plot(c["trace"]["t"], c["trace"]["sole_m"], label=lab)
        axes[1].plot(c["trace"]["t"], c["trace"]["material_force_n"], label=lab)
    axes[0].set_ylabel("sole height (m)")
    axes[1].set_ylabel("material force (N)")
    axes[1].set_xlabel("time (s)")
    axes[0].legend(fontsize=7, ncol=2)
    axes[0].set_title("guided-foot probe: 18 kg guided G1 sole, 350 N cap (load 0.75 s, lift 0.5 s, hold 0.25 s)")
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path
