"""Classical terramechanics, computed by our own code from cited coefficients: an independent check
of the MPM force-depth curves (neither our soil code nor Newton is involved).

- **Bekker pressure-sinkage** (Bekker 1969; coefficients as tabulated in J. Y. Wong, *Theory of
  Ground Vehicles*, 4th ed., 2008, Table 2.3): p = (k_c / b + k_phi) z^n for a plate of smaller
  dimension b at sinkage z.
- **Bearing capacity of a shallow footing** (Terzaghi 1943 with Vesic's factors, Vesic 1973/1975,
  and De Beer's shape factors as given by Vesic): q_u = c N_c s_c + gamma D N_q s_q
  + 0.5 gamma B N_gamma s_gamma, with N_q = e^(pi tan phi) tan^2(45 deg + phi/2),
  N_c = (N_q - 1) cot phi, N_gamma = 2 (N_q + 1) tan phi, s_c = 1 + (B/L)(N_q/N_c),
  s_q = 1 + (B/L) tan phi, s_gamma = 1 - 0.4 B/L; depth factors left out (they raise q_u), so the
  estimate is the general-shear failure pressure of a footing at embedment D.
- **Resistive force theory** (Li, Zhang & Goldman 2013, Science 339: 1408): vertical stress
  sigma_z = zeta alpha_z^gen(beta, gamma) |z| with the generic Fourier coefficients of their
  supplementary material; zeta (N/cm^3) depends on the medium. For a horizontal plate moving
  straight down alpha_z^gen = 1, so the plate force is zeta |z| A. No zeta is asserted for our
  sand here: ``rft_zeta_implied`` gives the zeta an MPM curve implies, to compare with published
  media.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from softtrack.errors import InputError

GRAVITY = 9.81


@dataclass(frozen=True)
class BekkerSoil:
    """Bekker's pressure-sinkage parameters (SI: k_c in N/m^(n+1), k_phi in N/m^(n+2), c in Pa)."""
    name: str
    n: float
    k_c: float
    k_phi: float
    cohesion: float
    friction_angle_deg: float
    source: str


# Wong (2008), Table 2.3
DRY_SAND = BekkerSoil("dry sand (Land Locomotion Lab)", n=1.1, k_c=0.99e3, k_phi=1528.43e3, cohesion=1.04e3,
                      friction_angle_deg=28.0, source="Wong 2008, Table 2.3")
CLAYEY_SOIL = BekkerSoil("clayey soil (Thailand), 38 % moisture", n=0.5, k_c=13.19e3, k_phi=692.15e3,
                         cohesion=4.14e3, friction_angle_deg=13.0, source="Wong 2008, Table 2.3")


def bekker_pressure(z, b: float, soil: BekkerSoil) -> np.ndarray:
    """Pressure (Pa) under a plate of smaller dimension ``b`` (m) at sinkage ``z`` (m, >= 0)."""
    return (soil.k_c / b + soil.k_phi) * np.maximum(np.asarray(z, float), 0.0) ** soil.n


def bearing_factors(friction_angle_deg: float) -> tuple[float, float, float]:
    """(N_c, N_q, N_gamma) of Vesic for a friction angle in degrees (phi = 0: N_c = pi + 2)."""
    phi = math.radians(friction_angle_deg)
    if phi < 1e-9:
        return math.pi + 2.0, 1.0, 0.0
    nq = math.exp(math.pi * math.tan(phi)) * math.tan(math.pi / 4 + phi / 2) ** 2
    return (nq - 1.0) / math.tan(phi), nq, 2.0 * (nq + 1.0) * math.tan(phi)


def bearing_capacity(cohesion: float, friction_angle_deg: float, unit_weight: float, width: float, length: float,
                     embedment) -> np.ndarray:
    """Ultimate bearing pressure (Pa) of a rectangular footing ``width`` x ``length`` (m, width <=
    length) at embedment depth ``embedment`` (m; the overburden gamma D), soil unit weight in N/m^3."""
    nc, nq, ng = bearing_factors(friction_angle_deg)
    ratio = width / length
    tan_phi = math.tan(math.radians(friction_angle_deg))
    sc, sq, sg = 1.0 + ratio * nq / nc, 1.0 + ratio * tan_phi, 1.0 - 0.4 * ratio
    d = np.maximum(np.asarray(embedment, float), 0.0)
    return cohesion * nc * sc + unit_weight * d * nq * sq + 0.5 * unit_weight * width * ng * sg


# Li, Zhang & Goldman (2013), supplementary material: generic coefficients of the discrete Fourier fit
RFT_GENERIC = {"A00": 0.206, "A10": 0.169, "B11": 0.212, "B01": 0.358, "Bm11": 0.055,
               "C11": -0.124, "C01": 0.253, "Cm11": 0.007, "D10": 0.088}


def rft_alpha_generic(beta, gamma) -> tuple[np.ndarray, np.ndarray]:
    """Generic (alpha_x, alpha_z) of a plate element at attack angle ``beta`` and intrusion angle
    ``gamma`` (rad; beta = 0 is a horizontal plate, gamma = pi/2 straight intrusion, where the generic
    alpha_z is 1, its maximum)."""
    c = RFT_GENERIC
    beta, gamma = np.asarray(beta, float), np.asarray(gamma, float)
    az = (c["A00"] + c["A10"] * np.cos(2 * beta) + c["B11"] * np.sin(2 * beta + gamma) + c["B01"] * np.sin(gamma)
          + c["Bm11"] * np.sin(-2 * beta + gamma))
    ax = (c["C11"] * np.cos(2 * beta + gamma) + c["C01"] * np.cos(gamma) + c["Cm11"] * np.cos(-2 * beta + gamma)
          + c["D10"] * np.sin(2 * beta))
    return ax, az


def rft_plate_force(z, area_m2: float, zeta_n_per_cm3: float) -> np.ndarray:
    """Vertical RFT force (N) on a horizontal plate pushed straight down to depth ``z`` (m)."""
    _, az = rft_alpha_generic(0.0, math.pi / 2)
    return zeta_n_per_cm3 * float(az) * np.maximum(np.asarray(z, float), 0.0) * 100.0 * area_m2 * 1.0e4


def rft_zeta_implied(z, force, area_m2: float) -> float:
    """The zeta (N/cm^3) whose RFT plate force best fits (least squares through the origin) a curve."""
    z, force = np.asarray(z, float), np.asarray(force, float)
    unit = rft_plate_force(z, area_m2, 1.0)
    return float((unit @ force) / (unit @ unit))


def classical_band(z, width: float, length: float, density: float, friction_angle_deg: float,
                   cohesion: float = 0.0, bekker: tuple[BekkerSoil, ...] = (DRY_SAND,)) -> dict:
    """Forces (N) on a ``width`` x ``length`` plate at sinkages ``z`` (m) from each classical estimate,
    and the band between their lowest and highest: Bekker for each tabulated soil, and the bearing
    capacity of our material (its density and friction angle) at embedment z."""
    z = np.asarray(z, float)
    area = width * length
    curves = {f"bekker: {s.name}": bekker_pressure(z, width, s) * area for s in bekker}
    curves["bearing capacity (ours)"] = bearing_capacity(cohesion, friction_angle_deg, density * GRAVITY, width,
                                                         length, z) * area
    stack = np.stack(list(curves.values()))
    return {"z_m": z, "curves": curves, "low": stack.min(axis=0), "high": stack.max(axis=0)}


def undrained_band(z, width: float, length: float, density: float, yield_stress: float, viscosity: float = 0.0,
                   speed: float = 0.0) -> dict:
    """Forces (N) on a ``width`` x ``length`` plate at embedments ``z`` (m) in a purely cohesive (phi = 0)
    soil: the undrained bearing capacity q_u = c_u N_c s_c + gamma D (Prandtl's N_c = pi + 2, De Beer's
    s_c = 1 + (B/L)/N_c; Skempton 1951 for the embedded footing without its depth factor).

    Our mud's strength is a Bingham yield stress s on the norm of the deviatoric stress (Newton's
    rheology caps |dev sigma| at s), so its shear strength in simple shear is c_u = s / sqrt(2): the band's
    low end. The high end adds the viscous stress at the drive's shear rate (eta v / B) to s itself, a
    deliberately generous upper estimate of the rate-enhanced strength."""
    z = np.asarray(z, float)
    area = width * length
    low_c = yield_stress / math.sqrt(2.0)
    high_c = yield_stress + viscosity * speed / width
    curves = {f"undrained bearing capacity, c_u = s/sqrt(2) = {low_c:.0f} Pa":
              bearing_capacity(low_c, 0.0, density * GRAVITY, width, length, z) * area,
              f"undrained bearing capacity, c_u = s + eta v/B = {high_c:.0f} Pa":
              bearing_capacity(high_c, 0.0, density * GRAVITY, width, length, z) * area}
    stack = np.stack(list(curves.values()))
    return {"z_m": z, "curves": curves, "low": stack.min(axis=0), "high": stack.max(axis=0)}


# ---- the band check of the shipped MPM reference curves (`softtrack probe band`) -----------------

PLATE_WIDTH_M, PLATE_LENGTH_M = 0.0725, 0.206  # the left-foot footprint the probes' plate covers


@dataclass(frozen=True)
class BandConfig:
    """The shipped MPM force-depth curves against the classical terramechanics band (JSON + figure)."""
    curves: tuple[str, ...] = ()
    """Shipped curve names (src/softtrack/data/fidelity/*.json, without .json); empty: all of them."""
    depths_cm: tuple[float, ...] = (2.0, 4.0, 6.0, 8.0)
    """Sole depths (cm) at which the curves are compared (0.05 s averages of the loading branch)."""
    out: Path = Path("runs/probe-band")
    """Run directory."""
    force: bool = False
    """Replace a finished run in --out (otherwise refused)."""


BAND_SPEED_MPS = 0.05  # the probes' vertical drive speed (the viscous term of the mud band)


def material_bands(z) -> dict[str, dict]:
    """The classical band of each material over sinkages ``z`` (m) on the left-foot footprint: sand from
    Bekker's dry sand and the drained bearing capacity at our friction angle; mud from the undrained
    bearing capacity of its own yield stress and viscosity (report section 4.2 values)."""
    from softtrack.soil.materials import MUD, SAND

    return {"sand": classical_band(z, PLATE_WIDTH_M, PLATE_LENGTH_M, SAND.density,
                                   math.degrees(math.atan(SAND.explicit["friction"]))),
            "mud": undrained_band(z, PLATE_WIDTH_M, PLATE_LENGTH_M, MUD.density, MUD.explicit["yield_stress"],
                                  MUD.explicit["viscosity"], BAND_SPEED_MPS)}


def band_rows(docs: dict[str, dict], z) -> dict[str, dict]:
    """Per force-depth case (name -> case document): its loading force at sinkages ``z`` (m), its material's
    classical band there, whether it lies inside, and the RFT zeta it implies."""
    from softtrack.probes.force_depth import sole_projected_area
    from softtrack.probes.reference_curves import loading_force

    bands = material_bands(z)
    rows = {}
    for name, doc in docs.items():
        s = doc["settings"]
        band = bands[s["material"]]
        # the estimates are pressures on the footprint rectangle; a sole carries them on its own plan area
        area = sole_projected_area(s["sole"])
        scale = area / (PLATE_WIDTH_M * PLATE_LENGTH_M)
        mpm = np.array([np.nan if f is None else f for f in loading_force(doc, z)])
        low, high = band["low"] * scale, band["high"] * scale
        rows[name] = {"material": s["material"], "sole": s["sole"], "voxel_m": s["voxel_m"],
                      "sole_area_m2": area, "depths_m": np.asarray(z).tolist(), "mpm_force_n": mpm.tolist(),
                      "band_low_n": low.tolist(), "band_high_n": high.tolist(),
                      "curves_n": {k: (v * scale).tolist() for k, v in band["curves"].items()},
                      "inside": ((mpm >= low) & (mpm <= high)).tolist(),
                      "rft_zeta_implied_n_per_cm3": rft_zeta_implied(z, np.nan_to_num(mpm), area)}
    return rows


def band_description() -> dict:
    """What the band is made of, with its sources (written beside every band check)."""
    return {"plate_m": [PLATE_WIDTH_M, PLATE_LENGTH_M],
            "sand": {"density_kg_m3": 1600.0, "friction_angle_deg": math.degrees(math.atan(0.75)),
                     "bekker": [DRY_SAND.name + ", " + DRY_SAND.source],
                     "bearing_capacity": "Terzaghi with Vesic factors, De Beer shape factors, no depth factors"},
            "mud": {"density_kg_m3": 1500.0, "yield_stress_pa": 300.0, "viscosity_pa_s": 100.0,
                    "speed_mps": BAND_SPEED_MPS,
                    "bearing_capacity": "undrained (phi = 0): Prandtl N_c, De Beer s_c, Skempton; c_u from s/sqrt(2) "
                                        "to s + eta v / B"},
            "rft_generic": "Li, Zhang & Goldman 2013 (zeta implied, not asserted)"}


def run_band(cfg: BandConfig) -> dict:
    from softtrack.probes.reference_curves import load_curve, shipped_curves
    from softtrack.provenance import RunDir, write_json

    names = list(cfg.curves) or shipped_curves()
    docs = {n: load_curve(n) for n in names}  # an unknown name is refused before the run directory exists
    holds = [n for n, d in docs.items() if not d["vertical"]]
    if cfg.curves and holds:
        raise InputError(f"--curves {', '.join(holds)}: static holds have no loading curve to put in the band")
    docs = {n: d for n, d in docs.items() if d["vertical"]}  # the band is about loading curves, not holds
    out = cfg.out
    run = RunDir(out, "probe band", cfg)
    z = np.array(cfg.depths_cm) / 100.0
    rows = {}
    try:
        rows = band_rows(docs, z)
        result = {"band": band_description(),
                  "curves": rows}
        write_json(out / "band.json", result)
        band_figure(rows, out / "band.png")
    except BaseException as e:
        run.finish("failed", error=f"{type(e).__name__}: {e}")
        raise
    run.finish("ok")
    return result


def band_figure(rows: dict, path) -> None:
    """One panel per material: the classical band (shaded), its estimates (dashed) and each MPM curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from softtrack.provenance import save_figure

    mats = sorted({r["material"] for r in rows.values()}) or ["sand"]
    fig, axes = plt.subplots(1, len(mats), figsize=(6.5 * len(mats), 4.5), squeeze=False)
    for ax, m in zip(axes[0], mats):
        mine = {k: r for k, r in rows.items() if r["material"] == m}
        first = next(iter(mine.values()), None)
        if first is not None:
            zc = np.array(first["depths_m"]) * 100
            ax.fill_between(zc, first["band_low_n"], first["band_high_n"], color="0.85", label="classical band")
            for k, v in first["curves_n"].items():
                ax.plot(zc, v, "--", lw=1, label=k)
        for r in mine.values():
            ax.plot(np.array(r["depths_m"]) * 100, r["mpm_force_n"], "o-", label=f"MPM {r['sole']}, voxel {r['voxel_m']} m")
        ax.set_xlabel("sole depth below the surface (cm)")
        ax.set_ylabel("vertical force on the left-foot footprint (N)")
        ax.set_title(f"MPM force-depth vs classical terramechanics (14 cm {m})", fontsize=9)
        ax.legend(fontsize=6)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
