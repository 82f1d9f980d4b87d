"""`softtrack calibrate --reference`: fit the surrogate to the converged MPM reference curves.

The reference is the finest-voxel foot cases of a `softtrack fidelity` study (its ``cases/``
folder) plus the curves shipped in the package (``--reference shipped``: those alone, so a refit
needs no MPM at all). Per material the surrogate is fitted to the loading/unloading curve at the
fit speed and the sideways drag on the fit bed depths, within physically bounded parameter ranges
(``REFERENCE_BOUNDS``, each with its source), and validated on what the fit never saw: the vertical
curve at the held-out speed, every curve of the held-out bed depths, and the static sinkage under
half the robot's weight (the surrogate runs the same free-body hold as MPM).

Bars (``calibrate.CALIBRATION_BARS``): RMS relative force error over the loaded phase <= 20 % and
sinkage error <= 1 cm on every held-out probe, per material and bed depth. The preset records the
reference (voxel, settings hashes, the study), the errors, its bar verdict, the date and the code
revision.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from softtrack.errors import InputError
from softtrack.probes.calibrate import CALIBRATION_BARS, CalibrateConfig, _replay, errors, fit_material, overlay_figure
from softtrack.probes.force_depth import LATER_MPM_FIELDS
from softtrack.probes.guided import GRAVITY, ProbeBed
from softtrack.soil.surrogate import HANDSET_MATERIALS, SurrogateMaterial

DT = 0.005
NORMAL_PARAMETERS = ("k_phi", "n", "k_unload", "suction", "floor_length")
REFERENCE_PARAMETERS = {"sand": ("k_phi", "n", "k_unload", "floor_length", "alpha_lateral", "friction_angle", "relax_K"),
                        "mud": ("k_phi", "n", "k_unload", "floor_length", "alpha_lateral", "suction", "relax_K")}
"""Mud's viscosity is not fitted: it stays the MPM mud's own 100 Pa s (report section 4.2). Measured 2026-12-17:
fitted on the drag it fell to its 10 Pa s bound and the held-out 0.10 m/s loading curve missed (RMS 0.289),
because MPM's loading force rises ~20 % from 0.05 to 0.10 m/s; at 100 Pa s it meets the bar (0.171)."""
FLOOR_PARAMETERS = ("floor_length",)
"""Fitted only where the fit spans two or more bed depths (one depth cannot tell the floor from the Bekker law)."""
START_EXPONENTS = (0.3, 0.7, 1.1)
"""The normal stage starts from each Bekker exponent and keeps the best fit (one start fell into a local
minimum on mud: n 0.89 where the curve is concave)."""
REFERENCE_ITERATIONS = 50

# Physically bounded fit ranges. Sand: Bekker's n, k_phi and phi of the sands in Wong (2008), Theory of
# Ground Vehicles, Table 2.3 (dry sand n 1.1, k_phi 1528 kN/m^(n+2), phi 28 deg; LETE sand n 0.79, k_phi
# 5301, phi 31.5 deg; sandy loams n 0.3-0.7, phi 28-30 deg), k_phi widened x3 each way because Bekker's
# moduli depend on the plate (Wong 2008 section 2.4) and the surrogate presses 1 cm capsules, not plates;
# phi up to 40 deg to include our MPM sand's own tan(phi) = 0.75 (36.9 deg). Lateral coefficient:
# Rankine's passive coefficient tan^2(45 + phi/2) at 25 deg (2.5) up to RFT's generic alpha_x = 0.37
# for a vertical plate moving sideways (Li, Zhang & Goldman 2013) with zeta up to 4 N/cm^3, over rho g:
# 0.37 * 4e6 / (1600 * 9.81) = 94, rounded to 100. Unloading modulus: Wong's (2008, section 2.4.3)
# k_u = A_u z_u with A_u ~ 5e8 N/m^4 for sand at 2-10 cm (1e7-5e7 Pa/m), widened x10 each way.
# Mud: no published clay is as weak as our 300 Pa Bingham mud (Wong's clays: c 2-70 kPa), so its ranges
# come from its own rheology (report section 4.2: yield stress 300 Pa, viscosity 100 Pa s) and the
# undrained bearing capacity (probes.terramechanics.undrained_band): the pressure stays near
# c_u N_c s_c + gamma z, nearly flat in z, so n in [0.05, 1], k_phi up to 1e6; viscosity within x10 of
# the MPM mud's; suction (extraction stress) up to 2 N_c c_u = 3 kPa.
REFERENCE_BOUNDS = {
    "sand": {"k_phi": (5.0e5, 1.6e7), "n": (0.5, 1.5), "k_unload": (1.0e6, 5.0e8), "alpha_lateral": (1.0, 100.0),
             "friction_angle": (math.radians(25.0), math.radians(40.0)), "relax_K": (0.001, 0.05),
             "floor_length": (1.0e-4, 0.036)},
    "mud": {"k_phi": (1.0e3, 1.0e6), "n": (0.05, 1.0), "k_unload": (1.0e5, 5.0e8), "alpha_lateral": (0.1, 20.0),
            "viscosity": (10.0, 1000.0), "suction": (1.0, 3.0e3), "relax_K": (0.001, 0.05),
            "floor_length": (1.0e-4, 0.036)},
}
BOUND_SOURCES = {
    "sand": "Wong 2008 Table 2.3 sands (k_phi x3 each way), MPM sand phi 36.9 deg, Rankine K_p to RFT generic "
            "alpha_x (Li, Zhang & Goldman 2013), Wong 2008 section 2.4.3 unloading modulus x10",
    "mud": "the MPM mud's own rheology (report 4.2: 300 Pa, 100 Pa s) and its undrained bearing capacity "
           "(Prandtl/Skempton); no published clay is this weak; floor length as for sand",
}


def reference_cases(reference: str, material: str, voxel: float) -> dict[float, dict]:
    """Per bed depth, the reference cases of one material: ``fit`` speed curves are picked later; here
    every foot case at ``voxel`` (50 iterations, h/2, the default bed) as {"vertical": {speed: doc},
    "drag": doc, "hold": doc}."""
    from softtrack.probes.fidelity import all_cases
    from softtrack.probes.reference_curves import shipped_by_hash

    shipped = shipped_by_hash()
    if reference == "shipped":
        docs = shipped
    else:
        store = Path(reference) / "cases"
        if not store.is_dir():
            raise InputError(f"--reference {reference}: no fidelity study there (no cases/ folder); give the "
                             "--out of `softtrack fidelity` or `shipped`")
        docs = all_cases(store, shipped)
    bed = {"x": list(ProbeBed().x), "y": list(ProbeBed().y)}
    out: dict[float, dict] = {}
    for doc in docs.values():
        s = doc["settings"]
        if (s["material"], s["sole"], s["voxel_m"], s["bed_m"]) != (material, "foot", voxel, bed):
            continue
        if s["mpm"]["max_iterations"] != REFERENCE_ITERATIONS or s.get("settle_s", 0.0) > 0 or any(
                s["mpm"].get(k, v) != v for k, v in LATER_MPM_FIELDS.items()):
            continue
        per = out.setdefault(s["bed_depth_m"], {"vertical": {}})
        for v in doc["vertical"]:
            per["vertical"][v["speed_mps"]] = doc
        if doc.get("drag"):
            per["drag"] = doc
        if "hold" in doc:
            per["hold"] = doc
    return out


def vertical_curve(doc: dict, speed: float, sole: float) -> dict:
    (v,) = [v for v in doc["vertical"] if v["speed_mps"] == speed]
    z = np.array(v["sole_z_m"])
    pos = np.stack([np.zeros_like(z), np.zeros_like(z), z - sole], axis=1)
    return {"pos": pos, "travel": z, "F": np.array(v["force_z_n"]), "axis": 2}


def drag_curve(doc: dict, sole: float) -> dict:
    d = doc["drag"][0]
    x = np.array(d["x_m"])
    pos = np.stack([x, np.zeros_like(x), np.full_like(x, d["sole_z_m"] - sole)], axis=1)
    dt = doc["settings"]["dt_s"]
    n_down = int(round((0.01 - d["sole_z_m"]) / (0.05 * dt)))  # the probe's descent before the drag
    z_down = np.linspace(0.01, d["sole_z_m"], n_down + 1)
    descent = np.stack([np.zeros_like(z_down), np.zeros_like(z_down), z_down - sole], axis=1)
    return {"pos": pos, "prefix": descent, "travel": x, "F": np.array(d["force_x_n"]), "axis": 0,
            "Fz": np.array(d["force_z_n"])}


def surrogate_hold(material: str, depth: float, params: SurrogateMaterial, load_n: float, duration_s: float,
                   sole: float, dt: float = DT, device: str = "cpu") -> dict:
    """The MPM static hold, on the surrogate: a free, rotation-locked foot of weight ``load_n`` released at rest
    on the surface, stopped by the rigid bed floor; its sinkage is the mean over the last 0.2 s (as
    ``force_depth.static_hold``)."""
    from softtrack.probes.calibrate import surrogate_soil

    soil, step = surrogate_soil(material, depth, params, dt, device)
    mass = load_n / GRAVITY
    z, vz, fz = -sole, 0.0, 0.0
    n = int(round(duration_s / dt))
    zs = np.zeros(n)
    floor = -depth - sole  # the rigid bed floor (a MuJoCo contact in closed loop; a static box in MPM)
    for k in range(n):
        vz += dt * (fz / mass - GRAVITY)
        z += dt * vz
        if z < floor:
            z, vz = floor, max(vz, 0.0)
        fz = step(np.array([0.0, 0.0, z]))[2]
        zs[k] = z + sole
    tail = max(1, int(round(0.2 / dt)))
    return {"sinkage_m": float(-zs[-tail:].mean()), "sole_z_m": zs.tolist()}


def _data(cases: dict, depth: float, fit_speed: float, heldout_speed: float, sole: float) -> dict:
    per = cases[depth]
    out = {}
    if fit_speed in per["vertical"]:
        out["fit"] = vertical_curve(per["vertical"][fit_speed], fit_speed, sole)
    if heldout_speed in per["vertical"]:
        out["heldout"] = vertical_curve(per["vertical"][heldout_speed], heldout_speed, sole)
    if "drag" in per:
        out["drag"] = drag_curve(per["drag"], sole)
    if "hold" in per:
        out["hold"] = per["hold"]["hold"]
    return out


def _hashes(cases: dict, depth: float) -> list[str]:
    per = cases[depth]
    docs = [*per["vertical"].values(), per.get("drag"), per.get("hold")]
    return sorted({d["settings_sha256"] for d in docs if d is not None})


def validate_material(material: str, params: SurrogateMaterial, data: dict, voxel: float, sole: float,
                      fit_depths, device: str = "cpu") -> dict:
    """Errors of one material's parameters on every curve of every depth, each marked held-out or fitted."""
    out = {}
    for depth, c in data.items():
        held_depth = depth not in fit_depths
        row = {}
        for key in ("fit", "heldout", "drag"):
            if key in c:
                F = _replay(material, depth, params, c[key], DT, device)
                e = errors(c[key], F, voxel)
                e["held_out"] = held_depth or key == "heldout"
                row[key] = e
                if key == "drag" and "Fz" in c[key]:  # the drag's vertical force (what shear relaxation is for)
                    ez = errors({**c[key], "F": c[key]["Fz"], "axis": 2}, F, voxel)
                    row["drag_z"] = {"rms_relative_force_error": ez["rms_relative_force_error"], "held_out": e["held_out"]}
        if "hold" in c:
            h = c["hold"]
            sur = surrogate_hold(material, depth, params, h["load_n"], h["duration_s"], sole, device=device)
            row["hold"] = {"load_n": h["load_n"], "static_sinkage_mpm_m": h["sinkage_m"],
                           "static_sinkage_surrogate_m": sur["sinkage_m"],
                           "sinkage_error_m": abs(h["sinkage_m"] - sur["sinkage_m"]), "held_out": True}
        out[f"{depth:.2f}"] = row
    return out


def verdict(report: dict) -> dict:
    """``calibrated`` when every held-out force curve meets the force bar and every held-out sinkage (the
    static hold where there is one, else the depth at which the loading curve carries 163 N) the sinkage bar."""
    misses, checked = [], 0
    for m, r in report.items():
        for d, row in r["errors"].items():
            where = f"{m} {float(d) * 100:.0f} cm"
            for key in ("fit", "heldout", "drag", "drag_z"):
                e = row.get(key)
                if e is None or not e["held_out"]:
                    continue
                checked += 1
                v = e["rms_relative_force_error"]
                if v is None or not v <= CALIBRATION_BARS["rms_relative_force_error"]:
                    misses.append(f"{where} {key}: RMS relative force error {v if v is None else round(v, 3)} > 0.2")
            sink = row.get("hold") or next((row[k] for k in ("heldout", "fit") if k in row and row[k]["held_out"]), None)
            if sink is not None:
                checked += 1
                v = sink["sinkage_error_m"]
                if not v <= CALIBRATION_BARS["sinkage_error_m"]:
                    misses.append(f"{where} {'static hold' if 'load_n' in sink else 'loading'}: sinkage error "
                                  f"{v * 100:.2f} cm > 1 cm")
    ok = checked > 0 and not misses
    return {"calibrated": ok, "bar_misses": misses, "held_out_checks": checked,
            "label": "calibrated: meets its bars" if ok else
            (f"fitted, NOT calibrated: misses {len(misses)} of {checked} held-out checks (see bar_misses)"
             if checked else "fitted, NOT calibrated: no held-out probe to check it on")}


def run_reference_fit(cfg: CalibrateConfig, progress=print) -> dict:
    from softtrack.probes.guided import left_foot_shapes
    from softtrack.provenance import RunDir, git_revision, write_json

    _, sole = left_foot_shapes()
    voxel = cfg.mpm.voxel
    plan = {}
    for m in cfg.materials:  # everything is looked up before the run directory exists
        cases = reference_cases(str(cfg.reference), m, voxel)
        fit_depths = [d for d in cfg.depths if d in cases and cfg.fit_speed_mps in cases[d]["vertical"]
                      and d not in cfg.heldout_depths]  # a held-out depth is never fitted
        if not fit_depths:
            raise InputError(f"--reference {cfg.reference}: no {m} foot case at voxel {voxel} m and "
                             f"{cfg.fit_speed_mps} m/s on the bed depths {list(cfg.depths)} (have: "
                             f"{sorted(cases) or 'none'}); run `softtrack fidelity` for them first")
        plan[m] = (cases, fit_depths)
    from softtrack.soil.config import check_device

    check_device(cfg.device)
    run = RunDir(cfg.out, "calibrate --reference", cfg)
    try:
        mats, report = {}, {}
        for m, (cases, fit_depths) in plan.items():
            depths = sorted({*fit_depths, *(d for d in cfg.heldout_depths if d in cases)}, reverse=True)
            data = {d: _data(cases, d, cfg.fit_speed_mps, cfg.heldout_speed_mps, sole) for d in depths}
            names = REFERENCE_PARAMETERS[m]
            progress(f"fitting {m} ({', '.join(names)}) to {len(fit_depths)} bed depth(s) at voxel {voxel} m")
            fit_data = {d: data[d] for d in fit_depths}
            # two stages: the normal response (Bekker modulus, exponent, unloading, mud's suction) from the vertical
            # curves, then the drag's (lateral coefficient, shear, mud's viscosity, shear relaxation) from its
            # sideways and vertical forces
            # with the normal response fixed; one joint fit trades the loading curve for the drag (measured:
            # sand RMS 0.72 on its own loading curve), whose vertical pressure the surrogate cannot relax
            normal = tuple(k for k in names if k in NORMAL_PARAMETERS
                           and (k not in FLOOR_PARAMETERS or len(fit_depths) > 1))
            starts = [fit_material(m, fit_data, voxel, DT, cfg.max_evaluations, bounds=REFERENCE_BOUNDS[m],
                                   names=normal, branches=("fit",),
                                   base=replace(HANDSET_MATERIALS[m], n=n0, k_phi=1.0e6 * 0.04 ** (1.0 - n0)),
                                   device=cfg.device)
                      for n0 in START_EXPONENTS]
            first, info1 = min(starts, key=lambda r: r[1]["cost"])
            info1 = {**info1, "starts": [{"n0": n0, "cost": r[1]["cost"], "n": r[0].n, "k_phi": r[0].k_phi}
                                         for n0, r in zip(START_EXPONENTS, starts)]}
            horizontal = tuple(k for k in names if k not in NORMAL_PARAMETERS)
            mats[m], info2 = fit_material(m, fit_data, voxel, DT, cfg.max_evaluations, bounds=REFERENCE_BOUNDS[m],
                                          names=horizontal,
                                          branches=("drag", "drag_z"),
                                          base=replace(first, relax_K=0.01), device=cfg.device)
            info = {"normal": info1, "horizontal": info2}
            report[m] = {"optimizer": info, "fit_depths_m": fit_depths, "bounds": REFERENCE_BOUNDS[m],
                         "bounds_source": BOUND_SOURCES[m],
                         "fitted": [*normal, *horizontal],
                         "at_bound": [k for k in (*normal, *horizontal)
                                      if _at_bound(getattr(mats[m], k), REFERENCE_BOUNDS[m][k])],
                         "reference_cases": {f"{d:.2f}": _hashes(cases, d) for d in depths},
                         "errors": validate_material(m, mats[m], data, voxel, sole, fit_depths, cfg.device)}
            overlay_figure(m, data, mats[m], voxel, cfg.out / f"calibration_{m}.png", cfg.device)
        preset = {"materials": {k: asdict(v) for k, v in mats.items()},
                  "fitted_to": {"engine": "newton implicit MPM", "reference": str(cfg.reference), "voxel_m": voxel,
                                "max_iterations": REFERENCE_ITERATIONS, "sole": "foot",
                                "fit_speed_mps": cfg.fit_speed_mps, "heldout_speed_mps": cfg.heldout_speed_mps,
                                "fit_depths_m": sorted({d for _, fd in plan.values() for d in fd}),
                                "heldout_depths_m": list(cfg.heldout_depths)},
                  "errors": report, "bars": CALIBRATION_BARS,
                  "date": _dt.date.today().isoformat(), "code_revision": git_revision()}
        preset.update(verdict(report))
        write_json(cfg.out / "surrogate_preset.json", preset)
        write_json(cfg.out / "calibration.json", preset)
    except BaseException as e:
        run.finish("failed", error=f"{type(e).__name__}: {e}")
        raise
    run.finish("ok", devices={"surrogate_fit": cfg.device, "mpm_reference_curves": "none run (read from files)"})
    return preset


def _at_bound(v: float, bounds: tuple[float, float]) -> bool:
    lo, hi = bounds
    return bool(abs(math.log(v / lo)) < 0.02 or abs(math.log(hi / v)) < 0.02)
