"""`softtrack fidelity`: the soil convergence study over force-depth probe cases.

Every combination of the given materials, bed depths, soles, voxels and solver iteration caps is
one force-depth case (``probes.force_depth``). Each case is cached by the SHA-256 of its settings
(``force_depth.case_settings``) in ``OUT/cases/``, so an interrupted study resumes where it
stopped and a long case runs once; the reference curves shipped in the package
(``src/softtrack/data/fidelity/``) count as cached cases when their settings match. Output:
``fidelity.json`` (per case the loading force at the table's depths; per series the change from
one voxel to the next finer), ``force_depth.png`` (force vs depth, one line per voxel) and the band
check of the sand cases against classical terramechanics (``probes.terramechanics``).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np

from softtrack.hashing import sha256_json
from softtrack.probes.force_depth import ForceDepthConfig, case_settings
from softtrack.probes.guided import ProbeBed
from softtrack.probes.reference_curves import loading_force, shipped_by_hash
from softtrack.soil.mpm import cpu_profile

TABLE_DEPTHS_M = (0.02, 0.04, 0.06)


@dataclass(frozen=True)
class FidelityConfig:
    """The soil convergence study: force-depth cases over voxels and solver settings, cached and resumable.
    MPM runs the CPU profile (fixed grid, padding 2) with the report's other settings."""
    materials: tuple[str, ...] = ("sand", "mud")
    depths: tuple[float, ...] = (0.14,)
    """Bed depths (m)."""
    soles: tuple[Literal["plate", "foot"], ...] = ("plate", "foot")
    """`plate` (one box over the left foot's footprint) and/or `foot` (the seven MJCF capsules)."""
    voxels: tuple[float, ...] = (0.08, 0.04)
    """MPM voxels (m), coarse to fine; 0.02 takes minutes per case here, 0.01 about 40 minutes."""
    iterations: tuple[int, ...] = (50,)
    """Solver iteration caps (the report's 50; 100 and 250 to see whether the answer converged)."""
    speed_mps: float = 0.05
    """Vertical drive speed."""
    drag: bool = True
    """Also drag the sole sideways at half the bed depth."""
    hold_load_n: float = 0.0
    """Also a static hold of the sole under this weight (N; 163.5 = half the G1's weight), 1 s: its sinkage
    goes in the table. 0: none (the shipped curves have none)."""
    bed: ProbeBed = field(default_factory=ProbeBed)
    """The material bed around the sole (m): --bed.x LO HI, --bed.y LO HI."""
    out: Path = Path("runs/fidelity")
    """Study folder; an interrupted study resumes in it, reusing every finished case."""
    force: bool = False
    """Rerun over a finished study folder (its cached cases in OUT/cases are kept and reused)."""


def case_configs(cfg: FidelityConfig) -> list[tuple[ForceDepthConfig, str, float]]:
    out = []
    for m in cfg.materials:
        for d in cfg.depths:
            for sole in cfg.soles:
                for it in cfg.iterations:
                    for h in cfg.voxels:
                        fd = ForceDepthConfig(materials=(m,), depths=(d,), speeds_mps=(cfg.speed_mps,),
                                              drag_depths_fraction=(0.5,) if cfg.drag else (), sole=sole, bed=cfg.bed,
                                              hold_load_n=cfg.hold_load_n,
                                              mpm=replace(cpu_profile(h), max_iterations=it))
                        out.append((fd, m, d))
    return out


def run_fidelity(cfg: FidelityConfig, progress: bool = True) -> dict:
    from softtrack.probes.force_depth import run_case
    from softtrack.provenance import RunDir, write_json
    from softtrack.soil.materials import material
    from softtrack.terrain.geometry import bed_for_depth

    for m in cfg.materials:
        material(m)  # unknown materials and depths fail before anything runs
    for d in cfg.depths:
        bed_for_depth(d)
    cfg.bed.check()
    cases = case_configs(cfg)
    run = RunDir(cfg.out, "fidelity", cfg)
    store = cfg.out / "cases"
    store.mkdir(parents=True, exist_ok=True)
    shipped = shipped_by_hash()
    rows = []
    try:
        bar = _bar(progress, len(cases))
        for fd, m, d in cases:
            settings = case_settings(fd, m, d)
            key = sha256_json(settings)
            path = store / f"{key[:16]}.json"
            if path.is_file():
                doc, source = json.loads(path.read_text()), "cached"
            elif key in shipped:
                doc, source = shipped[key], "shipped"
            else:
                t0 = time.perf_counter()
                doc = {"settings": settings, "settings_sha256": key, **run_case(fd, m, d),
                       "wall_time_s": time.perf_counter() - t0}
                source = "computed"
                write_json(path, doc)  # atomic: an interrupted case leaves nothing behind
            rows.append({"material": m, "bed_depth_m": d, "sole": fd.sole, "voxel_m": fd.mpm.voxel,
                         "max_iterations": fd.mpm.max_iterations, "settings_sha256": key, "source": source,
                         "wall_time_s": doc.get("wall_time_s"), "particles": doc.get("particles"),
                         "force_n_at": dict(zip([f"{z * 100:.0f}cm" for z in TABLE_DEPTHS_M],
                                                loading_force(doc, TABLE_DEPTHS_M))),
                         "drag_residual_n": _drag_residual(doc),
                         "static_sinkage_m": doc["hold"]["sinkage_m"] if "hold" in doc else None})
            bar(f"{m} {d * 100:.0f} cm {fd.sole} voxel {fd.mpm.voxel} it {fd.mpm.max_iterations}: {source}")
        result = {"cases": rows, "series": _series(rows), "table_depths_m": list(TABLE_DEPTHS_M)}
        write_json(cfg.out / "fidelity.json", result)
        figure(cfg, rows, store, shipped, cfg.out / "force_depth.png")
    except BaseException as e:
        run.finish("failed", error=f"{type(e).__name__}: {e}")
        raise
    run.finish("ok")
    return result


def _drag_residual(doc: dict) -> float | None:
    """Mean |horizontal force| over the last half of the drag (N), the residual resistance."""
    if not doc.get("drag"):
        return None
    fx = np.abs(np.array(doc["drag"][0]["force_x_n"]))
    return float(fx[len(fx) // 2:].mean())


def _series(rows: list[dict]) -> list[dict]:
    """For each (material, depth, sole, iterations): the relative change of each table force from one
    voxel to the next finer one."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["material"], r["bed_depth_m"], r["sole"], r["max_iterations"]), []).append(r)
    out = []
    for (m, d, sole, it), rs in groups.items():
        rs = sorted(rs, key=lambda r: -r["voxel_m"])
        steps = []
        for a, b in zip(rs, rs[1:]):
            steps.append({"from_voxel_m": a["voxel_m"], "to_voxel_m": b["voxel_m"],
                          "relative_change": {k: _change(a["force_n_at"][k], b["force_n_at"][k])
                                              for k in a["force_n_at"]},
                          "static_sinkage_change": _change(a["static_sinkage_m"], b["static_sinkage_m"])})
        out.append({"material": m, "bed_depth_m": d, "sole": sole, "max_iterations": it,
                    "voxels_m": [r["voxel_m"] for r in rs], "steps": steps})
    return out


def _change(coarse: float | None, fine: float | None) -> float | None:
    """Relative change from a coarser to a finer voxel's force, against the finer (None if either is missing)."""
    return None if coarse is None or fine is None or fine == 0 else (fine - coarse) / fine


def _bar(progress: bool, total: int):
    if not progress:
        return lambda msg: None
    from rich.console import Console

    console, done = Console(stderr=True), [0]

    def tick(msg: str) -> None:
        done[0] += 1
        console.print(f"[{done[0]}/{total}] {msg}")

    return tick


def figure(cfg: FidelityConfig, rows: list[dict], store: Path, shipped: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from softtrack.provenance import save_figure

    panels = sorted({(r["material"], r["bed_depth_m"], r["sole"]) for r in rows})
    fig, axes = plt.subplots(1, len(panels), figsize=(4.5 * len(panels), 4), squeeze=False)
    for ax, (m, d, sole) in zip(axes[0], panels):
        for r in rows:
            if (r["material"], r["bed_depth_m"], r["sole"]) != (m, d, sole):
                continue
            key = r["settings_sha256"]
            p = store / f"{key[:16]}.json"
            doc = json.loads(p.read_text()) if p.is_file() else shipped[key]
            (v,) = doc["vertical"]
            n = v["loading_samples"]
            ax.plot(-np.array(v["sole_z_m"][:n]) * 100, v["force_z_n"][:n], lw=1,
                    label=f"voxel {r['voxel_m'] * 100:g} cm, {r['max_iterations']} it")
        ax.set_title(f"{m}, {d * 100:.0f} cm bed, {sole}")
        ax.set_xlabel("sole depth below the surface (cm)")
        ax.set_ylabel("vertical force, loading (N)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
