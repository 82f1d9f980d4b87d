"""The fidelity page (``OUT/fidelity.html``): one self-contained HTML page of the soil convergence study.

Sections: the chosen reference settings; the convergence table (per series and voxel the loading
force at 2 / 4 / 6 cm, the drag residual and the static sinkage, with the change between the two
finest voxels and the Richardson extrapolation); the figures; the band check of the finest curves
against classical terramechanics; and the surrogate presets shipped in the package with their bar
verdicts. Everything on it is read from ``fidelity.json`` and the files beside it.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

from softtrack.pages import fmt, image_tag, intro, page, table

QUANTITIES = (("force_2cm_n", "F 2 cm (N)"), ("force_4cm_n", "F 4 cm (N)"), ("force_6cm_n", "F 6 cm (N)"),
              ("drag_residual_n", "drag residual (N)"), ("static_sinkage_m", "static sinkage (cm)"))


def _fmt(q: str, v) -> str:
    if v is None:
        return "–"
    return f"{v * 100:.2f}" if q == "static_sinkage_m" else f"{v:.0f}"


def _pct(v) -> str:
    return "–" if v is None else f"{v * 100:+.0f} %"


def convergence_rows(result: dict) -> list[list]:
    rows = []
    for s in result["series"]:
        name = (f"{s['material']} {s['bed_depth_m'] * 100:.0f} cm {s['sole']}, {s['max_iterations']} it, "
                f"h/{s['particles_per_voxel']}" + ("" if s["bed_m"] == result.get("default_bed_m") else ", other bed")
                + (f", settled {s['settle_s']:g} s" if s.get("settle_s") else "")
                + (f", collider margin {s['collider_margin_voxels']:g} voxel" if s.get("collider_margin_voxels") else ""))
        for p in s["voxels"]:
            rows.append([name, f"{p['voxel_m'] * 100:g}", *(_fmt(q, p.get(q)) for q, _ in QUANTITIES)])
        fin = s["finest_pair"]
        if fin:
            rows.append([name, "change, two finest", *(_pct(fin[q]["relative_change"]) if q in fin else "–"
                                                       for q, _ in QUANTITIES)])
            rows.append([name, "converged (< 20 %)", *(("yes" if fin[q]["converged"] else "NO") if q in fin else "–"
                                                       for q, _ in QUANTITIES)])
            rows.append([name, "Richardson limit", *(_richardson(fin.get(q), q) for q, _ in QUANTITIES)])
    return rows


def _richardson(f: dict | None, q: str) -> str:
    if not f or not f.get("richardson"):
        return "–"
    r = f["richardson"]
    if r.get("extrapolated") is None:
        return "n/a"
    return f"{_fmt(q, r['extrapolated'])} (p {r['observed_order']:.1f})"


def presets_section() -> str:
    from importlib import resources

    from softtrack.soil.surrogate import SurrogateConfig, shipped_presets

    rows = []
    default = SurrogateConfig().preset
    for name in shipped_presets():
        doc = json.loads(resources.files("softtrack").joinpath("data", "surrogate", f"{name}.json").read_text())
        fitted = doc.get("fitted_to", {})
        rows.append([f"{name} (the default)" if name == default else name, fitted.get("voxel_m", "–"),
                     fitted.get("reference", "MPM run"), doc.get("date", "–"),
                     doc.get("label", "–"), "; ".join(doc.get("bar_misses", [])[:6]) or "none"])
    return table(["preset", "reference voxel (m)", "reference", "date", "verdict", "bar misses (first 6)"], rows)


def write_page(out: Path, result: dict, band: dict | None) -> Path:
    """Write ``out/fidelity.html`` from a study's result (and its band check, if any)."""
    chosen = result.get("reference_settings", {})
    sections = [("Reference settings", "<p>" + html.escape(chosen.get("text", "")) + "</p>" + table(
        ["setting", "value"], [[k, v] for k, v in chosen.items() if k != "text"]))]
    sections.append(("Convergence table", "<p>Loading force at the table's sole depths (0.05 s averages of the "
                     "loading branch at 0.05 m/s), the drag residual (mean |F<sub>x</sub>| over the drag's last half) "
                     "and the static sinkage under 163.5 N (half the G1's weight), per voxel; then the change from "
                     "the second-finest to the finest voxel, whether it is below 20 %, and Richardson's limit where "
                     "three voxels halve in turn (n/a: the changes change sign or grow).</p>"
                     + table(["series", "voxel (cm)", *(h for _, h in QUANTITIES)], convergence_rows(result))))
    figs = ""
    for png, alt in (("force_depth.png", "loading force vs sole depth, one line per voxel"),
                     ("convergence.png", "table quantities vs voxel"), ("band.png", "band check")):
        if (out / png).is_file():
            figs += f"<h3>{html.escape(alt)}</h3>" + image_tag(out / png, alt)
    sections.append(("Figures", figs))
    if band:
        rows = []
        for name, r in band["curves"].items():
            for z, f, lo, hi, ok in zip(r["depths_m"], r["mpm_force_n"], r["band_low_n"], r["band_high_n"], r["inside"]):
                rows.append([name, f"{z * 100:.0f}", f"{f:.0f}", f"{lo:.0f}–{hi:.0f}", "inside" if ok else
                             ("BELOW" if f < lo else "ABOVE")])
        desc = [[f"{m}: {k}", fmt(v)] for m, d in band["band"].items() if isinstance(d, dict) for k, v in d.items()]
        desc += [[k, fmt(v)] for k, v in band["band"].items() if not isinstance(v, dict)]
        sections.append(("Band check against classical terramechanics",
                         table(["band", "value"], desc)
                         + table(["curve", "depth (cm)", "MPM (N)", "band (N)", "verdict"], rows)))
    art = []
    for c in result["cases"]:
        a = c.get("artefacts") or {}
        if not a:
            continue
        art.append([f"{c['material']} {c['bed_depth_m'] * 100:.0f} cm {c['sole']}", f"{c['voxel_m'] * 100:g}",
                    c["max_iterations"], c["particles_per_voxel"], c["speed_mps"],
                    *(("–" if a.get(k) is None else f"{a[k] * m:.{d}f}") for k, m, d in (
                        ("onset_height_m", 100, 2), ("onset_height_voxels", 1, 2), ("first_contact_spike_ratio", 1, 2),
                        ("sawtooth_rms_relative", 100, 1), ("sawtooth_rms_relative_short_window", 100, 1),
                        ("sawtooth_period_m", 100, 2)))])
    sections.append(("Artefacts of the loading curves", "<p>Contact onset: the sole's height above the surface "
                     "when |F| first exceeds 5 N (the drive starts 1 cm above it, so 1 cm means: force from the "
                     "start). Spike: the peak in the first voxel of penetration over the voxel-averaged force one "
                     "voxel deep. Saw-tooth: RMS of the raw force about its one-voxel travel average (in % of that "
                     "average), per tick and averaged over one 4-tick control step, and its dominant spatial "
                     "period.</p>" + table(["case", "voxel (cm)", "iterations", "per voxel", "speed (m/s)",
                                            "onset (cm)", "onset (voxels)", "spike ratio", "saw-tooth (%)",
                                            "saw-tooth, 4-tick window (%)", "period (cm)"], art)))
    sections.append(("Surrogate presets", presets_section()))
    cases = [[c["material"], f"{c['bed_depth_m'] * 100:.0f}", c["sole"], f"{c['voxel_m'] * 100:g}", c["max_iterations"],
              c["particles_per_voxel"], c["kind"], c["speed_mps"] or "–", c["particles"] or "–",
              "–" if c["wall_time_s"] is None else f"{c['wall_time_s'] / 60:.1f}", c["source"],
              c["settings_sha256"][:12]] for c in result["cases"]]
    sections.append(("Cases", table(["material", "bed (cm)", "sole", "voxel (cm)", "iterations", "per voxel", "kind",
                                     "speed (m/s)", "particles", "wall (min)", "source", "settings"], cases)))
    path = out / "fidelity.html"
    from softtrack.provenance import atomic_write_text

    n = len(result["cases"])
    voxels = sorted({c["voxel_m"] for c in result["cases"]})
    what = (f"{n} force-depth cases of Newton implicit MPM (a plate, the G1's foot capsules or a sole hull pressed "
            f"into, held in and dragged through sand and mud beds) at voxels {', '.join(f'{v * 100:g}' for v in voxels)} "
            "cm and the solver settings named per series, each cached by its settings hash.")
    how = ("A quantity is converged when it changes by less than 20 % between the two finest voxels of its series "
           "(or its Richardson limit is given); the band check puts the finest curves beside classical "
           "terramechanics computed from cited coefficients. Forces are in newtons, sinkage in cm below the surface.")
    atomic_write_text(path, page("softtrack soil fidelity", sections,
                                 lead=intro(what, how, html.escape(chosen.get("text", "no reference chosen")))))
    return path
