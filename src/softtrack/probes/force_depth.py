"""`softtrack probe force-depth`: material force versus depth and displacement for a driven sole.

The seven G1 left-foot capsules (or a plate), rotation locked and position-driven (a very
heavy guided body, so the material cannot push it off its path), go down at a set speed to
a set fraction of the bed depth and back up (loading and unloading curves), and are dragged
sideways at set depths (drag curves). These curves calibrate the fast surrogate.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Literal

import numpy as np

from softtrack.probes.guided import GRAVITY, GuidedState, ProbeBed, guided_soil, left_foot_shapes, material_step
from softtrack.provenance import save_figure
from softtrack.soil.backend import ColliderShape
from softtrack.soil.mpm import MPMConfig, cpu_profile

DRIVEN_MASS_KG = 1.0e6  # effectively kinematic; the same mass goes to MPM and the correction


@dataclass(frozen=True)
class ForceDepthConfig:
    """Force-depth, unloading and drag curves of a driven sole (report section 12.6)."""
    materials: tuple[Literal["sand", "mud"], ...] = ("sand", "mud")
    """Bed materials; each runs at every --depths."""
    depths: tuple[float, ...] = (0.02, 0.06, 0.14)
    """Bed depths (m, each in [0.02, 0.14]); the sole goes down to --max-depth-fraction of each."""
    speeds_mps: tuple[float, ...] = (0.05,)
    """Vertical drive speeds."""
    max_depth_fraction: float = 0.7
    """Deepest sole position as a fraction of the bed depth."""
    drag_depths_fraction: tuple[float, ...] = (0.5,)
    """Sole depths of the drag curves as fractions of the bed depth, each on a fresh bed after a 0.05 m/s
    descent; empty: no drag."""
    drag_speed_mps: float = 0.10
    """Sideways (+x) drag speed (m/s)."""
    drag_distance_m: float = 0.10
    """Sideways drag distance (m); the sole stops 0.2 m short of the bed's +x edge."""
    sole: Literal["foot", "plate", "hull"] = "foot"
    """`foot` (the seven MJCF capsules), `plate` (one box over the same footprint) or `hull` (one convex mesh
    around the capsules)."""
    dt: float = 0.005
    """Time step (s) of the driven path; the MPM material always steps 0.005 s (guided_soil), so another value
    changes the effective speeds: keep the default."""
    out: Path = Path("runs/probe-force-depth")
    """Run directory: force_depth.json, force_depth.png and the receipt."""
    force: bool = False
    """Replace a finished run in --out (otherwise refused)."""
    mpm: MPMConfig = field(default_factory=lambda: cpu_profile(0.04))
    """Newton implicit-MPM settings (CPU profile); the voxel is --voxel (4 cm by default)."""
    bed: ProbeBed = field(default_factory=ProbeBed)
    """The material bed (m, around the sole): --bed.x LO HI, --bed.y LO HI."""
    hold_load_n: float = 0.0
    """Static hold: the sole, as a free body of this weight (N), released at rest on the surface and
    left to sink for --hold-s (163.5 N is half the G1's 33.34 kg); 0: no hold."""
    hold_s: float = 1.0
    """Duration of the static hold (s); its sinkage is the mean over the last 0.2 s."""
    settle_s: float = 0.0
    """Let the bed settle under gravity for this long (s) with the sole 10 cm above it before each motion
    (the particles start on a regular lattice); 0: none (the shipped curves have none)."""
    device: str = "cpu"
    """Warp device of the MPM soil: cpu, cuda or cuda:N (recorded in config.json and the receipt)."""


LATER_MPM_FIELDS = {"particles_per_voxel": 2, "collider_margin_m": 0.0, "graph": "auto", "max_active_cells": 0,
                    "solve": "joint"}
"""MPM settings added after reference curves were shipped: they enter a case's key only when they differ
from these values (the ones every earlier case ran with), so the shipped curves keep their keys."""


def case_settings(cfg: ForceDepthConfig, material: str, depth: float) -> dict:
    """Every setting that can change one force-depth case's curves, as plain JSON: its cache key
    (``hashing.sha256_json`` of it) in the fidelity study and in the shipped reference curves."""
    from dataclasses import asdict

    return {"probe": "force-depth", "material": material, "bed_depth_m": depth, "voxel_m": cfg.mpm.voxel,
            "sole": cfg.sole, "dt_s": cfg.dt, "speeds_mps": list(cfg.speeds_mps),
            "max_depth_fraction": cfg.max_depth_fraction, "drag_depths_fraction": list(cfg.drag_depths_fraction),
            "drag_speed_mps": cfg.drag_speed_mps, "drag_distance_m": cfg.drag_distance_m,
            "bed_m": {"x": list(cfg.bed.x), "y": list(cfg.bed.y)},
            "mpm": {k: v for k, v in asdict(cfg.mpm).items() if k != "voxel" and LATER_MPM_FIELDS.get(k, ...) != v},
            "device": cfg.device,
            **({"hold_load_n": cfg.hold_load_n, "hold_s": cfg.hold_s} if cfg.hold_load_n > 0 else {}),
            **({"settle_s": cfg.settle_s} if cfg.settle_s > 0 else {})}


def sole_shapes(kind: str):
    shapes, sole = left_foot_shapes()
    if kind == "foot":
        return shapes, sole
    if kind == "plate":
        xs = [c for s in shapes for c in (s.pos[0] - s.size[1], s.pos[0] + s.size[1])]
        ys = [s.pos[1] for s in shapes]
        r = max(s.size[0] for s in shapes)
        box = ColliderShape("box", ((max(xs) + min(xs)) / 2, 0.0, sole + r), (1.0, 0.0, 0.0, 0.0),
                            ((max(xs) - min(xs)) / 2 + r, (max(ys) - min(ys)) / 2 + r, r))
        return (box,), sole
    if kind == "hull":
        return (sole_hull(shapes),), sole
    raise ValueError(f"unknown sole {kind!r}; use foot, plate or hull")


def sole_projected_area(kind: str) -> float:
    """The sole's projected (plan-view) area in m^2: the union of the capsules for `foot` (on a 0.5 mm
    grid), the convex mesh's outline for `hull`, the box for `plate`."""
    return _plan_area(kind)


@lru_cache(maxsize=None)
def _plan_area(kind: str, cell: float = 5e-4) -> float:
    from scipy.spatial import ConvexHull

    from softtrack.rotations import quat_apply

    shapes, _ = sole_shapes(kind)
    if kind == "plate":
        (b,) = shapes
        return 4.0 * b.size[0] * b.size[1]
    if kind == "hull":
        (h,) = shapes
        return float(ConvexHull(np.array(h.mesh[0])[:, :2]).volume)
    xs, ys = np.arange(-0.1, 0.2, cell), np.arange(-0.06, 0.06, cell)
    X, Y = np.meshgrid(xs, ys)
    inside = np.zeros_like(X, bool)
    for s in shapes:
        r, half = s.size[0], s.size[1]
        axis, p = quat_apply(np.asarray(s.quat_wxyz), np.array([0.0, 0.0, 1.0])), np.asarray(s.pos)
        P = np.stack([X, Y, np.full_like(X, p[2])], -1) - p
        t = np.clip(P @ axis, -half, half)
        inside |= np.linalg.norm(P - t[..., None] * axis, axis=-1) <= r
    return float(inside.sum() * cell * cell)


def sole_hull(shapes, per_circle: int = 12):
    """One convex triangle mesh around the foot's capsules (scipy's Qhull over points on their surfaces),
    triangles wound outward: the sole without the gaps between the capsules."""
    from scipy.spatial import ConvexHull

    from softtrack.rotations import quat_apply

    pts = []
    a = np.linspace(0, 2 * np.pi, per_circle, endpoint=False)
    for s in shapes:
        r, half = s.size[0], s.size[1] if s.kind == "capsule" else 0.0
        for u in (-1.0, -0.7, -0.35, -1e-6, 1e-6, 0.35, 0.7, 1.0):  # rings over the caps; +-1e-6: the cylinder's ends
            z_off = half * np.sign(u) + r * u
            rho = r * np.sqrt(max(1 - u * u, 0.0))
            for ang in a:
                local = np.array([rho * np.cos(ang), rho * np.sin(ang), z_off])  # capsule axis = local z
                pts.append(np.asarray(s.pos) + quat_apply(np.asarray(s.quat_wxyz), local))
    pts = np.array(pts)
    hull = ConvexHull(pts)
    verts = pts[hull.vertices]
    index = {v: i for i, v in enumerate(hull.vertices)}
    centre = verts.mean(axis=0)
    tris = []
    for simplex in hull.simplices:
        i, j, k = (index[v] for v in simplex)
        n = np.cross(verts[j] - verts[i], verts[k] - verts[i])
        tris.append((i, j, k) if n @ (verts[i] - centre) > 0 else (i, k, j))
    return ColliderShape("mesh", (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (),
                         (tuple(map(tuple, verts.tolist())), tuple(tris)))


def drive(soil, path_pos: np.ndarray, dt: float, timing: dict | None = None) -> np.ndarray:
    """Drive the body along positions (T, 3); returns the material force (T, 3) on it. ``timing``
    receives the ticks and the wall time per tick (ms)."""
    import time

    t0 = time.perf_counter()
    forces = np.zeros_like(path_pos)
    prev = path_pos[0]
    for k, p in enumerate(path_pos):
        vel = (p - prev) / dt if k else np.zeros(3)
        forces[k] = material_step(soil, GuidedState(pos=p, vel=vel))
        prev = p
    if timing is not None:
        timing.update(ticks=len(path_pos), ms_per_tick=(time.perf_counter() - t0) * 1e3 / max(len(path_pos), 1))
    return forces


def settle(soil, cfg: ForceDepthConfig, sole: float) -> None:
    """``cfg.settle_s`` of material steps with the sole held 10 cm above the surface (out of reach)."""
    for _ in range(int(round(cfg.settle_s / cfg.dt))):
        material_step(soil, GuidedState(pos=np.array([0.0, 0.0, 0.10 - sole]), vel=np.zeros(3)))


def static_hold(cfg: ForceDepthConfig, material: str, depth: float, shapes, sole: float) -> dict:
    """A free, rotation-locked sole of weight ``cfg.hold_load_n`` released at rest on the surface on a
    vertical guide: its sinkage after ``cfg.hold_s`` (the mean over the last 0.2 s)."""
    mass = cfg.hold_load_n / GRAVITY
    soil = guided_soil(material, depth, cfg.mpm, mass, shapes, cfg.bed, cfg.device)  # the same mass in MPM and the guide
    settle(soil, cfg, sole)
    st = GuidedState(pos=np.array([0.0, 0.0, -sole]), vel=np.zeros(3))
    f_mat = np.zeros(3)
    n = int(round(cfg.hold_s / cfg.dt))
    z, fz = np.zeros(n), np.zeros(n)
    for k in range(n):
        acc = f_mat[2] / mass - GRAVITY  # weight down, material up; x, y held
        st.vel = np.array([0.0, 0.0, st.vel[2] + cfg.dt * acc])
        st.pos = st.pos + cfg.dt * st.vel
        f_mat = material_step(soil, st)
        z[k], fz[k] = st.pos[2] + sole, f_mat[2]
    tail = max(1, int(round(0.2 / cfg.dt)))
    return {"load_n": cfg.hold_load_n, "duration_s": cfg.hold_s, "sinkage_m": float(-z[-tail:].mean()),
            "particles": int(sum(soil.particle_counts)),
            "force_last_0.2s_n": float(fz[-tail:].mean()), "sole_z_m": z.tolist(), "force_z_n": fz.tolist(),
            "finite": bool(np.isfinite(fz).all() and soil.particles_finite())}


def run_case(cfg: ForceDepthConfig, material: str, depth: float) -> dict:
    shapes, sole = sole_shapes(cfg.sole)
    mpm = cfg.mpm
    start = 0.01
    bottom = -cfg.max_depth_fraction * depth
    out = {"material": material, "depth_m": depth, "voxel_m": cfg.mpm.voxel, "sole": cfg.sole,
           "bed_m": {"x": list(cfg.bed.x), "y": list(cfg.bed.y)}, "vertical": [], "drag": []}
    for v in cfg.speeds_mps:
        soil = guided_soil(material, depth, mpm, DRIVEN_MASS_KG, shapes, cfg.bed, cfg.device)
        settle(soil, cfg, sole)
        out["particles"] = int(sum(soil.particle_counts))
        timing = {}
        n = int(round((start - bottom) / (v * cfg.dt)))
        down = np.linspace(start, bottom, n + 1)
        z = np.concatenate([down, down[::-1][1:]])
        pos = np.stack([np.zeros_like(z), np.zeros_like(z), z - sole], axis=1)
        F = drive(soil, pos, cfg.dt, timing)
        out["vertical"].append({"speed_mps": v, **timing, "sole_z_m": z.tolist(), "force_z_n": F[:, 2].tolist(),
                                "loading_samples": int(n + 1), "finite": bool(np.isfinite(F).all() and soil.particles_finite())})
    for frac in cfg.drag_depths_fraction:
        soil = guided_soil(material, depth, mpm, DRIVEN_MASS_KG, shapes, cfg.bed, cfg.device)
        settle(soil, cfg, sole)
        timing = {}
        zd = -frac * depth
        n_down = int(round((start - zd) / (0.05 * cfg.dt)))
        n_drag = int(round(cfg.drag_distance_m / (cfg.drag_speed_mps * cfg.dt)))
        z = np.concatenate([np.linspace(start, zd, n_down + 1), np.full(n_drag, zd)])
        x = np.concatenate([np.zeros(n_down + 1), np.linspace(0, cfg.drag_distance_m, n_drag + 1)[1:]])
        x = np.clip(x, None, cfg.bed.x[1] - 0.2)  # stay inside the bed
        pos = np.stack([x, np.zeros_like(z), z - sole], axis=1)
        F = drive(soil, pos, cfg.dt, timing)
        out["drag"].append({"depth_fraction": frac, "sole_z_m": zd, **timing, "x_m": x[n_down:].tolist(),
                            "force_x_n": F[n_down:, 0].tolist(), "force_z_n": F[n_down:, 2].tolist(),
                            "finite": bool(np.isfinite(F).all())})
    if cfg.hold_load_n > 0:
        out["hold"] = static_hold(cfg, material, depth, shapes, sole)
        out.setdefault("particles", out["hold"].pop("particles"))
    return out


def run_force_depth(cfg: ForceDepthConfig, progress=None) -> dict:
    from softtrack.probes.guided import run_material_depth_cases

    return run_material_depth_cases(cfg, "force-depth", run_case, figure, progress)


def figure(cases, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for c in cases:
        lab = f"{c['material']} {c['depth_m'] * 100:.0f} cm"
        for v in c["vertical"]:
            axes[0].plot(-np.array(v["sole_z_m"]) * 100, v["force_z_n"], label=f"{lab}, {v['speed_mps']} m/s")
        for d in c["drag"]:
            axes[1].plot(np.array(d["x_m"]) * 100, np.abs(d["force_x_n"]), label=f"{lab}, depth {d['sole_z_m'] * 100:.1f} cm")
    axes[0].set_xlabel("sole depth below the surface (cm)")
    axes[0].set_ylabel("vertical material force (N)")
    axes[0].set_title("loading and unloading")
    axes[1].set_xlabel("drag displacement (cm)")
    axes[1].set_ylabel("|horizontal material force| (N)")
    axes[1].set_title("drag")
    for a in axes:
        a.legend(fontsize=6)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path
