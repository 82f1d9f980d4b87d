"""`softtrack fidelity`: the soil convergence study over force-depth probe cases.

Every combination of the given materials, bed depths, soles, solver iteration caps, particle
spacings and voxels is one force-depth case per vertical drive speed (``probes.force_depth``; the
sideways drag rides with the first speed) and, with ``--hold-load-n``, one static-hold case. Each
case is cached by the SHA-256 of its settings (``force_depth.case_settings``) in ``OUT/cases/``, so
an interrupted study resumes where it stopped and a long case runs once; the reference curves
shipped in the package (``src/softtrack/data/fidelity/``) count as cached cases.

The table and figures cover every case in ``OUT/cases`` plus every shipped curve, so a study grows
over several invocations (the solver sweep at 4 and 2 cm, then 1 cm at the settings chosen) and
the last one reports all of it. Output: ``fidelity.json`` (per case the loading force at the table's
depths, the drag residual and the static sinkage; per series of voxels the change from one voxel to
the next finer, the change between the two finest, and a Richardson extrapolation where three
voxels halve in turn), ``force_depth.png`` (force vs depth, one line per voxel) and
``convergence.png`` (force at the table's depths and static sinkage vs voxel).
"""

from __future__ import annotations

import json
import math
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
REFERENCE_SPEED_MPS = 0.05
"""The convergence series compare the vertical cases at this drive speed (the report's probe speed);
cases at other speeds are held-out data for the surrogate's calibration."""
SHORT_WINDOW_TICKS = 4
"""The short averaging window of the artefact measure: 4 ticks of 5 ms, one control step."""
CONVERGED_BELOW = 0.20
"""A quantity is converged when it changes by less than this fraction between the two finest voxels."""


@dataclass(frozen=True)
class FidelityConfig:
    """The soil convergence study: force-depth cases over voxels and solver settings, cached and resumable.
    MPM runs the CPU profile (fixed grid, padding 2) with the report's other settings."""
    materials: tuple[str, ...] = ("sand", "mud")
    """Materials: sand and/or mud (report section 4.2)."""
    depths: tuple[float, ...] = (0.14,)
    """Bed depths (m)."""
    soles: tuple[Literal["plate", "foot", "hull"], ...] = ("plate", "foot")
    """`plate` (one box over the left foot's footprint), `foot` (the seven MJCF capsules) and/or `hull` (one
    convex mesh around the capsules)."""
    voxels: tuple[float, ...] = (0.08, 0.04)
    """MPM voxels (m), coarse to fine; 0.02 takes minutes per case here, 0.01 about 40 minutes."""
    iterations: tuple[int, ...] = (50,)
    """Solver iteration caps (the report's 50; 100 and 250 to see whether the answer converged)."""
    particles_per_voxel: tuple[int, ...] = (2,)
    """Particles per voxel along each axis: 2 (spacing h/2, the report's) and/or 3 (h/3)."""
    speeds_mps: tuple[float, ...] = (REFERENCE_SPEED_MPS,)
    """Vertical drive speeds (m/s), one case each; the convergence series use 0.05."""
    drag: bool = True
    """Also drag the sole sideways at half the bed depth (in the case at 0.05 m/s, or else at the first speed)."""
    collider_margin_voxels: float = 0.0
    """Signed offset of the sole's collider surface as MPM sees it, in voxels (-0.25: h/4 inward, where the
    probes measure contact onset; 0: the report's, as the shipped curves)."""
    settle_s: float = 0.0
    """Let each bed settle under gravity this long (s) before the probe moves (0: none, as the shipped curves)."""
    hold_load_n: float = 0.0
    """Also a static-hold case per voxel and setting: the sole under this weight (N; 163.5 = half the
    G1's weight) for 1 s; its sinkage goes in the table. 0: none."""
    bed: ProbeBed = field(default_factory=ProbeBed)
    """The material bed around the sole (m): --bed.x LO HI, --bed.y LO HI."""
    out: Path = Path("runs/fidelity")
    """Study folder (fidelity.html, fidelity.json, figures, cases/); an interrupted study resumes in it, reusing
    every finished case."""
    force: bool = False
    """Rerun over a finished study folder (its cached cases in OUT/cases are kept and reused)."""
    device: str = "cpu"
    """Warp device of the MPM soil: cpu, cuda or cuda:N; part of each case's key (a GPU case never reuses a
    CPU one), recorded in config.json and the receipt."""


def case_configs(cfg: FidelityConfig) -> list[tuple[ForceDepthConfig, str, float]]:
    out = []
    speeds = cfg.speeds_mps
    drag_speed = REFERENCE_SPEED_MPS if REFERENCE_SPEED_MPS in speeds else (speeds[0] if speeds else None)
    for m in cfg.materials:
        for d in cfg.depths:
            for sole in cfg.soles:
                for it in cfg.iterations:
                    for ppv in cfg.particles_per_voxel:
                        for h in cfg.voxels:
                            mpm = replace(cpu_profile(h), max_iterations=it, particles_per_voxel=ppv,
                                          collider_margin_m=cfg.collider_margin_voxels * h)
                            base = ForceDepthConfig(materials=(m,), depths=(d,), sole=sole, bed=cfg.bed, mpm=mpm,
                                                    settle_s=cfg.settle_s, device=cfg.device)
                            for v in cfg.speeds_mps:
                                drag = (0.5,) if cfg.drag and v == drag_speed else ()
                                out.append((replace(base, speeds_mps=(v,), drag_depths_fraction=drag), m, d))
                            if cfg.hold_load_n > 0:
                                out.append((replace(base, speeds_mps=(), drag_depths_fraction=(),
                                                    hold_load_n=cfg.hold_load_n), m, d))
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
    from softtrack.soil.config import check_device

    check_device(cfg.device)
    cases = case_configs(cfg)
    run = RunDir(cfg.out, "fidelity", cfg)
    store = cfg.out / "cases"
    store.mkdir(parents=True, exist_ok=True)
    shipped = shipped_by_hash()
    try:
        bar = _bar(progress, len(cases))
        this_run = {}
        for fd, m, d in cases:
            settings = case_settings(fd, m, d)
            key = sha256_json(settings)
            path = store / f"{key[:16]}.json"
            if path.is_file():
                source = "cached"
            elif key in shipped:
                source = "shipped"
            else:
                t0 = time.perf_counter()
                doc = {"settings": settings, "settings_sha256": key, **run_case(fd, m, d),
                       "wall_time_s": time.perf_counter() - t0}
                source = "computed"
                write_json(path, doc)  # atomic: an interrupted case leaves nothing behind
            this_run[key] = source
            bar(f"{_label(settings)}: {source}")
        docs = all_cases(store, shipped)
        rows = [case_row(doc, this_run.get(k, "shipped" if k in shipped else "cached"), k in this_run)
                for k, doc in docs.items()]
        rows.sort(key=_order)
        result = {"cases": rows, "series": series(rows), "table_depths_m": list(TABLE_DEPTHS_M),
                  "reference_speed_mps": REFERENCE_SPEED_MPS, "converged_below": CONVERGED_BELOW,
                  "default_bed_m": {"x": list(ProbeBed().x), "y": list(ProbeBed().y)},
                  "reference_settings": reference_settings(rows)}
        band = band_check(rows, docs, cfg.out / "band.png")
        result["band"] = band
        write_json(cfg.out / "fidelity.json", result)
        force_figure(rows, docs, cfg.out / "force_depth.png")
        convergence_figure(result["series"], cfg.out / "convergence.png")
        from softtrack.probes.fidelity_page import write_page

        write_page(cfg.out, result, band)
    except BaseException as e:
        run.finish("failed", error=f"{type(e).__name__}: {e}")
        raise
    run.finish("ok", devices={"soil": cfg.device})
    return result


def _reference_rows(rows: list[dict]) -> list[dict]:
    """The vertical cases at the reference speed with the report's solver settings (50 iterations, h/2) on
    the default bed; among them the finest voxel of each (material, bed depth, sole)."""
    bed = {"x": list(ProbeBed().x), "y": list(ProbeBed().y)}
    pool = [r for r in rows if r["kind"] == "vertical" and r["speed_mps"] == REFERENCE_SPEED_MPS
            and r["max_iterations"] == 50 and r["particles_per_voxel"] == 2 and r["bed_m"] == bed
            and not r.get("settle_s") and not r.get("collider_margin_voxels")]
    best: dict[tuple, dict] = {}
    for r in pool:
        k = (r["material"], r["bed_depth_m"], r["sole"])
        if k not in best or r["voxel_m"] < best[k]["voxel_m"]:
            best[k] = r
    return [best[k] for k in sorted(best)]


def reference_settings(rows: list[dict]) -> dict:
    """The settings of the reference curves: the finest voxel run with the report's solver settings."""
    ref = _reference_rows(rows)
    if not ref:
        return {"text": "no case yet"}
    voxel = min(r["voxel_m"] for r in ref)
    return {"voxel_m": voxel, "max_iterations": 50, "particles_per_voxel": 2, "grid": "fixed, padding 2 (CPU profile)",
            "cases": [f"{r['material']} {r['bed_depth_m'] * 100:.0f} cm {r['sole']} at {r['voxel_m']} m"
                      for r in ref if r["voxel_m"] == voxel],
            "text": f"The reference curves are the finest voxel afforded here ({voxel * 100:g} cm) at the report's "
                    "solver settings (50 iterations, particles at h/2); see the convergence table for how far they "
                    "are from converged."}


def band_check(rows: list[dict], docs: dict[str, dict], png: Path) -> dict | None:
    """The finest reference curves of the 14 cm beds against the classical band (``probes.terramechanics``)."""
    from softtrack.probes.terramechanics import band_description, band_figure, band_rows

    ref = [r for r in _reference_rows(rows) if r["bed_depth_m"] == 0.14]
    if not ref:
        return None
    named = {f"{r['material']} {r['sole']} voxel {r['voxel_m']}": docs[r["settings_sha256"]] for r in ref}
    brows = band_rows(named, np.array([0.02, 0.04, 0.06, 0.08]))
    band_figure(brows, png)
    return {"band": band_description(), "curves": brows}


def all_cases(store: Path, shipped: dict) -> dict[str, dict]:
    """Every case of the study folder and every shipped curve, by settings hash."""
    docs = dict(shipped)
    for p in sorted(store.glob("*.json")):
        doc = json.loads(p.read_text())
        docs[doc["settings_sha256"]] = doc
    return docs


def _label(s: dict) -> str:
    kind = f"hold {s['hold_load_n']:g} N" if not s["speeds_mps"] else f"{s['speeds_mps'][0]} m/s"
    return (f"{s['material']} {s['bed_depth_m'] * 100:.0f} cm {s['sole']} voxel {s['voxel_m']} "
            f"it {s['mpm']['max_iterations']} h/{s['mpm'].get('particles_per_voxel', 2)} {kind}")


def case_row(doc: dict, source: str, in_this_run: bool) -> dict:
    s = doc["settings"]
    vertical = bool(s["speeds_mps"])
    return {"material": s["material"], "bed_depth_m": s["bed_depth_m"], "sole": s["sole"], "voxel_m": s["voxel_m"],
            "max_iterations": s["mpm"]["max_iterations"], "particles_per_voxel": s["mpm"].get("particles_per_voxel", 2),
            "bed_m": s["bed_m"], "settle_s": s.get("settle_s", 0.0),
            "collider_margin_voxels": round(s["mpm"].get("collider_margin_m", 0.0) / s["voxel_m"], 4),
            "kind": "vertical" if vertical else "hold",
            "speed_mps": s["speeds_mps"][0] if vertical else None, "settings_sha256": doc["settings_sha256"],
            "source": source, "in_this_run": in_this_run, "wall_time_s": doc.get("wall_time_s"),
            "particles": doc.get("particles"),
            "force_n_at": (dict(zip([f"{z * 100:.0f}cm" for z in TABLE_DEPTHS_M], loading_force(doc, TABLE_DEPTHS_M)))
                           if vertical else None),
            "drag_residual_n": _drag_residual(doc),
            "static_sinkage_m": doc["hold"]["sinkage_m"] if "hold" in doc else None,
            "artefacts": artefacts(doc) if vertical else None}


def artefacts(doc: dict) -> dict:
    """The loading curve's artefacts, measured: where contact starts (the sole's height above the surface
    when |F| first exceeds 5 N; negative: below), the first-contact spike (the peak force within the first
    voxel of penetration over the voxel-averaged force one voxel deep) and the saw-tooth (RMS of the raw
    force about its one-voxel travel average, over that average's RMS, on the loaded part of the branch,
    and the dominant spatial period of that residual; and the saw-tooth left when the force is averaged
    over a short window of SHORT_WINDOW_TICKS ticks instead of one tick)."""
    from softtrack.probes.calibrate import voxel_average

    (v,) = doc["vertical"]
    h = doc["settings"]["voxel_m"]
    n = v["loading_samples"]
    z, f = np.array(v["sole_z_m"][:n]), np.array(v["force_z_n"][:n])
    hit = np.flatnonzero(np.abs(f) > 5.0)
    out = {"onset_height_m": float(z[hit[0]]) if len(hit) else None}
    out["onset_height_voxels"] = None if out["onset_height_m"] is None else out["onset_height_m"] / h
    avg = voxel_average(z, f, h)
    if len(hit):
        first = (z <= z[hit[0]]) & (z > z[hit[0]] - h)
        at_one = np.argmin(np.abs(z - (z[hit[0]] - h)))
        out["first_contact_spike_ratio"] = float(f[first].max() / avg[at_one]) if avg[at_one] > 0 else None
    # loaded, one voxel past the surface, and half a voxel short of the turn (where the travel average is one-sided)
    loaded = (avg > 0.1 * max(avg.max(), 1e-9)) & (z < -h) & (z > z.min() + h / 2)
    if loaded.sum() > 8:
        res = f[loaded] - avg[loaded]
        out["sawtooth_rms_relative"] = float(np.sqrt(np.mean(res ** 2)) / np.sqrt(np.mean(avg[loaded] ** 2)))
        # the same with the impulse averaged over a short window (4 ticks = one 50 Hz control step) before use
        k = SHORT_WINDOW_TICKS
        fw = np.convolve(np.pad(f, (k // 2, k - 1 - k // 2), mode="edge"), np.ones(k) / k, mode="valid")
        res_w = fw[loaded] - avg[loaded]
        out["sawtooth_rms_relative_short_window"] = float(np.sqrt(np.mean(res_w ** 2)) / np.sqrt(np.mean(avg[loaded] ** 2)))
        dz = abs(float(np.median(np.diff(z))))
        spec = np.abs(np.fft.rfft(res - res.mean()))
        freq = np.fft.rfftfreq(len(res), d=dz)
        k = int(np.argmax(spec[1:])) + 1
        out["sawtooth_period_m"] = float(1.0 / freq[k])
    return out


def _order(r: dict):
    return (r["material"], r["bed_depth_m"], r["sole"], r["max_iterations"], r["particles_per_voxel"],
            json.dumps(r["bed_m"]), -r["voxel_m"], r["kind"], r["speed_mps"] or 0)


def _drag_residual(doc: dict) -> float | None:
    """Mean |horizontal force| over the last half of the drag (N), the residual resistance."""
    if not doc.get("drag"):
        return None
    fx = np.abs(np.array(doc["drag"][0]["force_x_n"]))
    return float(fx[len(fx) // 2:].mean())


def series(rows: list[dict]) -> list[dict]:
    """For each (material, bed depth, sole, iterations, particle spacing, bed): per voxel the loading force
    at the table's depths (vertical case at the reference speed), the drag residual and the static
    sinkage; the relative change from one voxel to the next finer; the change between the two finest;
    and where the three finest voxels halve in turn, a Richardson extrapolation."""
    groups: dict[tuple, dict[float, dict]] = {}
    for r in rows:
        if r["kind"] == "vertical" and r["speed_mps"] != REFERENCE_SPEED_MPS:
            continue
        key = (r["material"], r["bed_depth_m"], r["sole"], r["max_iterations"], r["particles_per_voxel"],
               json.dumps(r["bed_m"], sort_keys=True), r.get("settle_s", 0.0), r.get("collider_margin_voxels", 0.0))
        per = groups.setdefault(key, {}).setdefault(r["voxel_m"], {"voxel_m": r["voxel_m"]})
        if r["kind"] == "vertical":  # a case without drag never erases another's drag residual
            per.update({f"force_{k}_n": v for k, v in r["force_n_at"].items()})
            if r["drag_residual_n"] is not None:
                per["drag_residual_n"] = r["drag_residual_n"]
        else:
            per["static_sinkage_m"] = r["static_sinkage_m"]
    quantities = [f"force_{z * 100:.0f}cm_n" for z in TABLE_DEPTHS_M] + ["drag_residual_n", "static_sinkage_m"]
    out = []
    for (m, d, sole, it, ppv, bed, settle_s, margin), per in groups.items():
        vox = sorted(per.values(), key=lambda p: -p["voxel_m"])
        steps = [{"from_voxel_m": a["voxel_m"], "to_voxel_m": b["voxel_m"],
                  "relative_change": {q: _change(a.get(q), b.get(q)) for q in quantities}}
                 for a, b in zip(vox, vox[1:])]
        finest = {}
        for q in quantities:
            have = [p for p in vox if p.get(q) is not None]
            if len(have) >= 2:
                a, b = have[-2], have[-1]
                ch = _change(a[q], b[q])
                finest[q] = {"voxels_m": [a["voxel_m"], b["voxel_m"]], "values": [a[q], b[q]], "relative_change": ch,
                             "converged": ch is not None and abs(ch) < CONVERGED_BELOW,
                             "richardson": richardson([(p["voxel_m"], p[q]) for p in have[-3:]]) if len(have) >= 3 else None}
        out.append({"material": m, "bed_depth_m": d, "sole": sole, "max_iterations": it, "particles_per_voxel": ppv,
                    "bed_m": json.loads(bed), "settle_s": settle_s, "collider_margin_voxels": margin, "voxels": vox,
                    "steps": steps, "finest_pair": finest})
    return out


def richardson(points: list[tuple[float, float]]) -> dict | None:
    """Richardson extrapolation of three (voxel, value) points whose voxels halve in turn: the observed order
    p = log2((f_4h - f_2h) / (f_2h - f_h)) and the extrapolated f_0 = f_h + (f_h - f_2h) / (2^p - 1).
    Defined only in the asymptotic range (differences of one sign, shrinking); otherwise the reason."""
    (h1, f1), (h2, f2), (h3, f3) = points
    if not (math.isclose(h1, 2 * h2, rel_tol=1e-6) and math.isclose(h2, 2 * h3, rel_tol=1e-6)):
        return {"extrapolated": None, "reason": f"voxels {h1}, {h2}, {h3} do not halve in turn"}
    e1, e2 = f2 - f1, f3 - f2
    if e1 == 0 or e2 == 0 or e1 * e2 < 0 or abs(e2) >= abs(e1):
        return {"extrapolated": None, "reason": "not in the asymptotic range: the changes "
                + ("change sign" if e1 * e2 < 0 else "do not shrink"), "changes": [e1, e2]}
    p = math.log2(e1 / e2)
    f0 = f3 + e2 / (2 ** p - 1)
    return {"extrapolated": f0, "observed_order": p, "finest_vs_extrapolated": (f3 - f0) / f0 if f0 else None}


def _change(coarse: float | None, fine: float | None) -> float | None:
    """Relative change from a coarser to a finer voxel's value, against the finer (None if either is missing)."""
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


def force_figure(rows: list[dict], docs: dict[str, dict], path: Path) -> None:
    """Loading force vs sole depth: one panel per (material, bed depth, sole), one line per voxel and setting
    (vertical cases at the reference speed on the default bed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from softtrack.provenance import save_figure

    shown = [r for r in rows if r["kind"] == "vertical" and r["speed_mps"] == REFERENCE_SPEED_MPS]
    panels = sorted({(r["material"], r["bed_depth_m"], r["sole"]) for r in shown})
    if not panels:
        return
    cols = min(4, len(panels))
    nrows = math.ceil(len(panels) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4.5 * cols, 3.8 * nrows), squeeze=False)
    for ax, (m, d, sole) in zip(axes.ravel(), panels):
        for r in shown:
            if (r["material"], r["bed_depth_m"], r["sole"]) != (m, d, sole):
                continue
            (v,) = docs[r["settings_sha256"]]["vertical"]
            n = v["loading_samples"]
            style = {50: "-", 100: "--", 250: ":"}.get(r["max_iterations"], "-.")
            extra = "" if r["particles_per_voxel"] == 2 else f", h/{r['particles_per_voxel']}"
            extra += "" if r["bed_m"] == {"x": list(ProbeBed().x), "y": list(ProbeBed().y)} else ", wide bed"
            ax.plot(-np.array(v["sole_z_m"][:n]) * 100, v["force_z_n"][:n], style, lw=1,
                    label=f"{r['voxel_m'] * 100:g} cm, {r['max_iterations']} it{extra}")
        ax.set_title(f"{m}, {d * 100:.0f} cm bed, {sole}", fontsize=9)
        ax.set_xlabel("sole depth below the surface (cm)")
        ax.set_ylabel("vertical force, loading (N)")
        ax.legend(fontsize=6)
    for ax in axes.ravel()[len(panels):]:
        ax.axis("off")
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)


def convergence_figure(ser: list[dict], path: Path) -> None:
    """Force at the table's depths and static sinkage against voxel, one line per series."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from softtrack.provenance import save_figure

    qs = [f"force_{z * 100:.0f}cm_n" for z in TABLE_DEPTHS_M] + ["static_sinkage_m"]
    fig, axes = plt.subplots(1, len(qs), figsize=(4.2 * len(qs), 3.8), squeeze=False)
    for ax, q in zip(axes[0], qs):
        for s in ser:
            pts = [(p["voxel_m"], p[q]) for p in s["voxels"] if p.get(q) is not None]
            if len(pts) < 1:
                continue
            h, f = zip(*pts)
            scale = 100 if q == "static_sinkage_m" else 1
            ax.plot(np.array(h) * 100, np.array(f) * scale, "o-", ms=3, lw=1,
                    label=f"{s['material']} {s['bed_depth_m'] * 100:.0f} cm {s['sole']} {s['max_iterations']} it"
                          + ("" if s["particles_per_voxel"] == 2 else f" h/{s['particles_per_voxel']}"))
        ax.set_xscale("log")
        ticks = sorted({p["voxel_m"] * 100 for s in ser for p in s["voxels"]}, reverse=True)
        ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
        ax.minorticks_off()
        ax.invert_xaxis()
        ax.set_xlabel("voxel (cm), finer to the right")
        ax.set_ylabel("static sinkage (cm)" if q == "static_sinkage_m" else "loading force (N), log scale")
        if q != "static_sinkage_m" and ax.lines:
            ax.set_yscale("log")  # sand's kilonewtons and mud's tens of newtons on one axis
        ax.set_title(q.replace("_", " "), fontsize=9)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=5)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
