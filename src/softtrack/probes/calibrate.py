"""`softtrack calibrate`: fit the surrogate to Newton MPM probe curves, and validate a preset.

For each material and bed depth, the MPM force-depth probe (driven G1 sole: vertical
loading/unloading at the fit speed, and a sideways drag at half depth) gives reference
curves; the surrogate replays exactly the same motions. scipy's least squares fits, per
material, the Bekker modulus and exponent, the unloading modulus, the lateral coefficient
and (mud) the viscosity and suction to the fit curves of all depths. The held-out curves are
the vertical motions at another speed. MPM's force saw-tooths once per voxel (docs/engine-facts.md §5),
so its curve is averaged over one voxel of travel before comparing. Errors: RMS relative
force error over the loaded phase (|F_mpm| > 10 % of its peak), and the sinkage error
(depth at which each model first carries the load of the driven foot's weight share).
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np

from softtrack.errors import InputError
from softtrack.probes.force_depth import ForceDepthConfig
from softtrack.probes.force_depth import run_case as mpm_force_depth
from softtrack.provenance import save_figure, save_npz
from softtrack.soil.mpm import MPMConfig, cpu_profile
from softtrack.soil.surrogate import (
    HANDSET_MATERIALS,
    HANDSET_PRESET,
    SurrogateConfig,
    SurrogateMaterial,
    SurrogateSoil,
)

FIT_PARAMETERS = {"sand": ("k_phi", "n", "k_unload", "alpha_lateral", "friction_angle"),
                  "mud": ("k_phi", "n", "k_unload", "alpha_lateral", "viscosity", "suction")}
BOUNDS = {"k_phi": (1e3, 1e9), "n": (0.3, 2.0), "k_unload": (1e5, 1e10), "alpha_lateral": (0.1, 200.0),
          "viscosity": (1.0, 1e4), "suction": (1.0, 1e5), "friction_angle": (0.005, 1.2)}
# (physical ranges keep the fit off degenerate corners)
LOAD_N = 163.0  # half the G1's weight: the sinkage comparison load


@dataclass(frozen=True)
class CalibrateConfig:
    """Fit the surrogate to MPM probe curves, or validate a preset (--validate)."""
    materials: tuple[Literal["sand", "mud"], ...] = ("sand", "mud")
    """Materials to fit (or validate); each gets its own surrogate parameters."""
    depths: tuple[float, ...] = (0.02, 0.06, 0.14)
    """Bed depths (m, each in [0.02, 0.14]) of the MPM probe curves; one fit per material spans them all
    (less --heldout-depths)."""
    fit_speed_mps: float = 0.05
    """Vertical drive speed (m/s) of the loading/unloading curves the surrogate is fitted to."""
    heldout_speed_mps: float = 0.10
    """Vertical drive speed (m/s) of the held-out curves, which judge the fit without entering it."""
    out: Path = Path("runs/calibrate")
    """Run directory: calibration.json, a fit's surrogate_preset.json, the cached MPM curves and the figures."""
    force: bool = False
    """Replace a finished run in --out (otherwise refused)."""
    validate: Path | None = None
    """A preset JSON to validate instead of fitting."""
    max_evaluations: int = 60
    """Least-squares function evaluations per material."""
    reuse_curves: Path | None = None
    """A folder with MPM curves from an earlier run (same voxel and speeds) to fit again without MPM."""
    closed_loop_s: float = 0.5
    """With --validate: robot-seconds of each dev clip run by the teacher under MPM and the surrogate."""
    reference: str | None = None
    """Fit to the MPM reference instead of running MPM: a `softtrack fidelity` study folder (its foot cases
    at --voxel, 50 iterations, plus the shipped curves) or `shipped` (the curves shipped in the package
    alone); the bounds are physical (probes/reference_fit.py) and held-out probes decide the verdict."""
    heldout_depths: tuple[float, ...] = ()
    """With --reference: bed depths left out of the fit; all their curves are held out."""
    mpm: MPMConfig = field(default_factory=lambda: cpu_profile(0.04))
    """MPM settings of the reference curves; --voxel 0.04 (the default) is the finest a 2-core CPU fits in
    minutes on the probe's small bed; 0.02 would want a GPU (--device cuda: built, never run here)."""
    device: str = "cpu"
    """Warp device (cpu, cuda, cuda:N) of everything calibrate runs: the MPM reference curves, the surrogate's
    one-foot replays of the fit (thousands of sequential one-link steps: expect a GPU to be launch-bound
    there) and the --validate closed loop. The receipt names each part's device."""


def voxel_average(x: np.ndarray, f: np.ndarray, voxel: float) -> np.ndarray:
    """Average a force curve over one voxel of travel, branch by branch (a loading branch is never
    averaged with the unloading branch that comes back through the same depths)."""
    x, f = np.asarray(x, float), np.asarray(f, float)
    dx = np.diff(x)
    turns = np.flatnonzero(np.sign(dx[1:]) * np.sign(dx[:-1]) < 0) + 1
    bounds = [0, *turns.tolist(), len(x) - 1]
    out = np.empty_like(f)
    for a, b in zip(bounds[:-1], bounds[1:]):
        seg = slice(a, b + 1)
        s = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(x[seg])))])
        fs = f[seg]
        for i in range(len(s)):
            out[a + i] = fs[np.abs(s - s[i]) <= voxel / 2].mean()
    return out


def surrogate_soil(material: str, depth: float, params: SurrogateMaterial, dt: float, device: str = "cpu"):
    """The surrogate under one rotation-locked G1 left foot on the probe's default bed, and a step function
    from the foot's position (3,) to the material force on it (3,)."""
    from softtrack.probes.guided import BED_X, BED_Y, left_foot_shapes
    from softtrack.soil.backend import ColliderBody, LinkStates, WorldSpec
    from softtrack.terrain.geometry import Strip, bed_for_depth

    shapes, _ = left_foot_shapes()
    body = ColliderBody("guided_foot", shapes, 1.0, (0, 0, 0), (1.0, 1.0, 1.0), (1, 0, 0, 0))
    world = WorldSpec(origin_xy=np.zeros(2), strips=(Strip(material, *BED_X),), rocks=(), bed=bed_for_depth(depth),
                      patch_x=BED_X, patch_y=BED_Y)
    soil = SurrogateSoil([world], [body], SurrogateConfig(preset=HANDSET_PRESET), dt=dt, device=device)  # materials next
    soil.set_materials({material: params})
    quat, zero = np.array([[[1.0, 0, 0, 0]]]), np.zeros((1, 1, 3))

    def step(p: np.ndarray) -> np.ndarray:
        return soil.step(LinkStates(pos=p[None, None], quat=quat, com_vel=zero, ang_vel=zero))[0, 0, :3]

    return soil, step


def surrogate_replay(material: str, depth: float, params: SurrogateMaterial, positions: np.ndarray, dt: float,
                     device: str = "cpu") -> np.ndarray:
    """The surrogate's force on the same driven G1 sole along the same positions (T, 3)."""
    _, step = surrogate_soil(material, depth, params, dt, device)
    return np.stack([step(p) for p in positions]) if len(positions) else np.zeros((0, 3))


def curves(cfg: CalibrateConfig, material: str, depth: float) -> dict:
    """MPM reference curves (fit speed + drag, held-out speed), cached in cfg.out (or cfg.reuse_curves)."""
    name = f"mpm_curves_{material}_{depth:.2f}_voxel{cfg.mpm.voxel}_v{cfg.fit_speed_mps}_{cfg.heldout_speed_mps}.npz"
    for d in [p for p in (cfg.reuse_curves, cfg.out) if p is not None]:
        if (Path(d) / name).is_file():
            return load_curves(Path(d) / name)
    out = _mpm_curves(cfg, material, depth)
    save_npz(Path(cfg.out) / name, **{f"{branch}.{k}": np.asarray(v) for branch, c in out.items() for k, v in c.items()})
    return out


def load_curves(path: Path) -> dict:
    """Cached MPM curves from an npz (arrays only: ``allow_pickle=False``, so a file cannot run code)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            out: dict = {}
            for key in z.files:
                branch, field = key.split(".", 1)
                v = z[key]
                out.setdefault(branch, {})[field] = int(v) if field == "axis" else v
    except (OSError, ValueError, EOFError) as e:
        raise InputError(f"--reuse-curves: {path} is not a readable curve file ({e}); delete it to recompute") from e
    missing = [b for b in ("fit", "heldout", "drag") if b not in out or not {"pos", "travel", "F", "axis"} <= set(out[b])]
    if missing:
        raise InputError(f"--reuse-curves: {path} lacks the branches {missing}; delete it to recompute")
    return out


def _mpm_curves(cfg: CalibrateConfig, material: str, depth: float) -> dict:
    from softtrack.probes.guided import left_foot_shapes

    _, sole = left_foot_shapes()
    fd = ForceDepthConfig(materials=(material,), depths=(depth,),
                          speeds_mps=(cfg.fit_speed_mps, cfg.heldout_speed_mps), mpm=cfg.mpm, device=cfg.device)
    case = mpm_force_depth(fd, material, depth)
    out = {}
    for v in case["vertical"]:
        z = np.array(v["sole_z_m"])
        pos = np.stack([np.zeros_like(z), np.zeros_like(z), z - sole], axis=1)
        key = "fit" if v["speed_mps"] == cfg.fit_speed_mps else "heldout"
        out[key] = {"pos": pos, "travel": z, "F": np.array(v["force_z_n"]), "axis": 2}
    d = case["drag"][0]
    x = np.array(d["x_m"])
    pos = np.stack([x, np.zeros_like(x), np.full_like(x, d["sole_z_m"] - sole)], axis=1)
    # the surrogate replays the whole drag motion including the descent (its memory matters)
    n_down = int(round((0.01 - d["sole_z_m"]) / (0.05 * fd.dt)))
    z_down = np.linspace(0.01, d["sole_z_m"], n_down + 1)
    descent = np.stack([np.zeros_like(z_down), np.zeros_like(z_down), z_down - sole], axis=1)
    out["drag"] = {"pos": pos, "prefix": descent, "travel": x, "F": np.array(d["force_x_n"]), "axis": 0}
    return out


CALIBRATION_BARS = {"rms_relative_force_error": 0.20, "sinkage_error_m": 0.01}
"""The calibration's bars on held-out probes: RMS relative force error over the loaded phase and
sinkage error (m). A preset is labelled calibrated only if every material and depth meets both."""


def bar_verdict(report: dict) -> dict:
    """``calibrated`` (every held-out error within CALIBRATION_BARS), a label, and each miss."""
    misses = []
    for m, r in report.items():
        for d, e in r["errors"].items():
            for k, bar in CALIBRATION_BARS.items():
                v = e["heldout"].get(k)
                if v is None or not v <= bar:
                    misses.append(f"{m} {float(d) * 100:.0f} cm: held-out {k} {v if v is None else round(v, 3)} > {bar}")
    return {"calibrated": not misses, "bar_misses": misses,
            "label": "calibrated: meets its bars" if not misses else
            f"fitted, NOT calibrated: misses {len(misses)} of its bars (see bar_misses)"}


def past_first_contact_voxel(curve: dict, voxel: float) -> np.ndarray:
    """Loading-branch samples more than one voxel of travel past MPM's first contact.

    MPM's contact activates a fraction of a voxel above the material and its first voxel of
    penetration carries a large transient (docs/engine-facts.md §5); this mask leaves that out.
    """
    z, F = curve["travel"], curve["F"]
    n = int(np.argmin(z)) + 1 if curve["axis"] == 2 else len(z)
    mask = np.zeros(len(z), bool)
    hit = np.flatnonzero(np.abs(F[:n]) > 5.0)
    if len(hit):
        mask[hit[0]:n] = True
        if curve["axis"] == 2:
            mask &= z < z[hit[0]] - voxel
    return mask


def fit_mask(curve: dict, ref: np.ndarray, voxel: float) -> np.ndarray:
    """The samples a vertical curve is fitted on: its loaded phase (|F| > 10 % of the peak, as the error
    measure), loading and unloading, less the loading branch's first voxel of contact."""
    z = curve["travel"]
    n = int(np.argmin(z)) + 1
    loaded = np.abs(ref) > 0.1 * np.abs(ref).max()
    first = np.zeros(len(z), bool)
    first[:n] = ~past_first_contact_voxel(curve, voxel)[:n]
    return loaded & ~first


def _rel_rms(got, ref, mask) -> float | None:
    if not mask.any():
        return None
    return float(np.sqrt(np.mean((got[mask] - ref[mask]) ** 2)) / max(np.sqrt(np.mean(ref[mask] ** 2)), 1e-9))


def errors(mpm_curve: dict, sur_F: np.ndarray, voxel: float) -> dict:
    ax = mpm_curve["axis"]
    ref = voxel_average(mpm_curve["travel"], mpm_curve["F"], voxel)
    got = sur_F[:, ax]
    loaded = np.abs(ref) > 0.1 * np.abs(ref).max()
    out = {"rms_relative_force_error": _rel_rms(got, ref, loaded),
           "rms_relative_force_error_past_first_voxel": _rel_rms(got, ref, loaded & past_first_contact_voxel(mpm_curve, voxel))}
    if ax == 2:
        z = mpm_curve["travel"]
        n = int(np.argmin(z)) + 1

        def sink_at_load(F):
            hit = np.flatnonzero(F[:n] >= LOAD_N)
            return float(-z[hit[0]]) if len(hit) else float(-z[n - 1])

        out["sinkage_at_163N_mpm_m"] = sink_at_load(ref)
        out["sinkage_at_163N_surrogate_m"] = sink_at_load(got)
        out["sinkage_error_m"] = abs(out["sinkage_at_163N_mpm_m"] - out["sinkage_at_163N_surrogate_m"])
    return out


def _replay(material, depth, params, curve, dt, device: str = "cpu"):
    if "prefix" in curve:
        F = surrogate_replay(material, depth, params, np.concatenate([curve["prefix"], curve["pos"]]), dt, device)
        return F[len(curve["prefix"]):]
    return surrogate_replay(material, depth, params, curve["pos"], dt, device)


def fit_material(material: str, data: dict, voxel: float, dt: float, max_nfev: int = 60,
                 bounds: dict | None = None, names: tuple[str, ...] | None = None,
                 branches: tuple[str, ...] = ("fit", "drag"),
                 base: SurrogateMaterial | None = None, device: str = "cpu") -> tuple[SurrogateMaterial, dict]:
    """Least squares (log-parameters, within ``bounds``) of the surrogate's ``names`` on the ``branches``
    (``fit``: the loaded phase of the vertical curve past MPM's first voxel of contact; ``drag``: the drag's
    sideways force; ``drag_z``: its vertical force) of every depth in ``data``."""
    from scipy.optimize import least_squares

    base = HANDSET_MATERIALS[material] if base is None else base
    names = FIT_PARAMETERS[material] if names is None else names
    bounds = BOUNDS if bounds is None else bounds
    lo = np.log([bounds[k][0] for k in names])
    hi = np.log([bounds[k][1] for k in names])
    start = {"k_phi": 1e6, "n": 1.0, "k_unload": 1e7, "friction_angle": 0.3}
    x0 = np.clip(np.log([start.get(k, max(getattr(base, k), 1e-3)) for k in names]), lo + 1e-6, hi - 1e-6)
    if base != HANDSET_MATERIALS[material]:  # a refinement starts from the parameters it is given
        x0 = np.clip(np.log([max(getattr(base, k), 1e-9) for k in names]), lo + 1e-6, hi - 1e-6)

    def params(x):
        return replace(base, **{k: float(np.exp(v)) for k, v in zip(names, x)})

    def residuals(x):
        p = params(x)
        res = []
        for depth, c in data.items():
            replays = {}
            for key in branches:
                name = "drag" if key == "drag_z" else key  # drag_z: the drag's vertical force
                if name not in c or (key == "drag_z" and "Fz" not in c[name]):
                    continue
                cur = c[name]
                if name not in replays:
                    replays[name] = _replay(material, depth, p, cur, dt, device)
                F, axis = (cur["Fz"], 2) if key == "drag_z" else (cur["F"], cur["axis"])
                ref = voxel_average(cur["travel"], F, voxel)
                got = replays[name][:, axis]
                mask = fit_mask(cur, ref, voxel) if key == "fit" else np.ones(len(ref), bool)
                if mask.any():
                    res.append((got[mask] - ref[mask]) / max(np.abs(ref[mask]).max(), 1.0))
        return np.concatenate(res)

    sol = least_squares(residuals, x0, bounds=(lo, hi), method="trf", max_nfev=max_nfev, diff_step=0.05)
    return params(sol.x), {"cost": float(sol.cost), "nfev": int(sol.nfev), "success": bool(sol.success)}


def run_calibrate(cfg: CalibrateConfig, progress=print) -> dict:
    from softtrack.provenance import RunDir, git_revision, write_json
    from softtrack.soil.config import check_device

    check_device(cfg.device)
    run = RunDir(cfg.out, "calibrate", cfg)
    try:
        if cfg.validate is not None:
            result = validate(cfg, progress)
        else:
            dt = 0.005
            mats, report = {}, {}
            for m in cfg.materials:
                data = {}
                for d in cfg.depths:
                    progress(f"MPM force-depth probe: {m}, {d * 100:.0f} cm, voxel {cfg.mpm.voxel} m")
                    data[d] = curves(cfg, m, d)
                progress(f"fitting {m} ({', '.join(FIT_PARAMETERS[m])})")
                mats[m], info = fit_material(m, data, cfg.mpm.voxel, dt, cfg.max_evaluations, device=cfg.device)
                per_depth = {}
                for d, c in data.items():
                    per_depth[f"{d:.2f}"] = {
                        "fit": errors(c["fit"], _replay(m, d, mats[m], c["fit"], dt, cfg.device), cfg.mpm.voxel),
                        "drag": errors(c["drag"], _replay(m, d, mats[m], c["drag"], dt, cfg.device), cfg.mpm.voxel),
                        "heldout": errors(c["heldout"], _replay(m, d, mats[m], c["heldout"], dt, cfg.device), cfg.mpm.voxel)}
                report[m] = {"optimizer": info, "errors": per_depth}
                figure(m, data, mats[m], cfg, cfg.out / f"calibration_{m}.png")
            preset = {"materials": {k: asdict(v) for k, v in mats.items()}, "fitted_to": {
                "engine": "newton implicit MPM", "voxel_m": cfg.mpm.voxel, "mpm_config": asdict(cfg.mpm),
                "depths_m": list(cfg.depths), "fit_speed_mps": cfg.fit_speed_mps,
                "heldout_speed_mps": cfg.heldout_speed_mps}, "errors": report,
                "date": _dt.date.today().isoformat(), "code_revision": git_revision()}
            preset.update(bar_verdict(report))
            write_json(cfg.out / "surrogate_preset.json", preset)
            result = preset
        write_json(cfg.out / "calibration.json", result)
    except BaseException as e:
        run.finish("failed", error=f"{type(e).__name__}: {e}")
        raise
    run.finish("ok", devices={"mpm_reference_curves": cfg.device, "closed_loop": cfg.device, "surrogate_fit": cfg.device})
    return result


def validate(cfg: CalibrateConfig, progress=print) -> dict:
    from softtrack.soil.surrogate import load_materials

    mats, info = load_materials(str(cfg.validate))
    dt = 0.005
    rows = {}
    for m in cfg.materials:
        for d in cfg.depths:
            progress(f"held-out MPM probe: {m}, {d * 100:.0f} cm")
            c = curves(cfg, m, d)
            rows[f"{m}@{d:.2f}"] = errors(c["heldout"], _replay(m, d, mats[m], c["heldout"], dt, cfg.device), cfg.mpm.voxel)
    closed = closed_loop(cfg, progress) if cfg.closed_loop_s > 0 else {}
    return {"validated_preset": str(cfg.validate), "preset_info": info, "voxel_m": cfg.mpm.voxel, "heldout": rows,
            "closed_loop": closed, "bars": {"rms_relative_force_error": 0.20, "sinkage_error_m": 0.01}}


def closed_loop(cfg: CalibrateConfig, progress=print) -> dict:
    """The teacher on short dev-clip segments of each material, under MPM and the surrogate, side by side."""
    from softtrack.eval.evaluate import EvaluateConfig, make_tasks, run_evaluation
    from softtrack.motion.library import resolve_clips
    from softtrack.soil.config import SoilConfig
    from softtrack.soil.surrogate import SurrogateConfig

    table = {}
    for backend in ("mpm", "surrogate"):
        progress(f"closed loop: teacher on {', '.join(cfg.materials)} under {backend}")
        ecfg = EvaluateConfig(families=tuple(cfg.materials), clips=("dev",), duration=cfg.closed_loop_s,
                              out=cfg.out / f"closed_loop_{backend}",
                              soil=SoilConfig(backend=backend, depth=max(cfg.depths), mpm=cfg.mpm, device=cfg.device,
                                              surrogate=SurrogateConfig(preset=str(cfg.validate))), force=True)
        res = run_evaluation(ecfg, progress=False, record_soil=True)
        coupling = res.pop("_coupling")
        res.pop("_runner")
        sole = np.array(coupling.trace["sole_z_m"])  # (ticks, soil envs, 2 feet)
        fams = [t.family for t in make_tasks(ecfg.families, resolve_clips(ecfg.clips))]
        for fam, r in res["families"].items():
            idx = [i for i, e in enumerate(coupling.soil_envs) if fams[e] == fam]
            depth = np.maximum(-sole[:, idx], 0.0) if len(idx) else np.zeros(1)
            table.setdefault(fam, {})[backend] = {
                "task_failures": r["task_failures"], "soil_contact_s": r["soil_contact_s"],
                "robot_seconds": r["robot_seconds"], "mean_sole_depth_m": float(depth.mean()),
                "max_sole_depth_m": float(depth.max()), "root_rmse_m": r["root_rmse_m"]}
    return table


def figure(material: str, data: dict, params: SurrogateMaterial, cfg: CalibrateConfig, path: Path) -> Path:
    return overlay_figure(material, data, params, cfg.mpm.voxel, path, cfg.device)


def overlay_figure(material: str, data: dict, params: SurrogateMaterial, voxel: float, path: Path,
                   device: str = "cpu") -> Path:
    """Per bed depth: MPM (raw and voxel-averaged) and the surrogate on the fit, held-out and drag curves
    (a branch a depth does not have stays empty)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(data), 3, figsize=(13, 3.2 * len(data)), squeeze=False)
    for r, (d, c) in enumerate(data.items()):
        for k, key in enumerate(("fit", "heldout", "drag")):
            ax = axes[r, k]
            if key not in c:
                ax.axis("off")
                continue
            cur = c[key]
            ref = voxel_average(cur["travel"], cur["F"], voxel)
            got = _replay(material, d, params, cur, 0.005, device)[:, cur["axis"]]
            xs = -cur["travel"] * 100 if key != "drag" else cur["travel"] * 100
            ax.plot(xs, cur["F"], color="0.75", lw=0.8, label="MPM (raw)")
            ax.plot(xs, ref, "k", lw=1.5, label="MPM, voxel-averaged")
            ax.plot(xs, got, "tab:orange", lw=1.5, label="surrogate")
            ax.set_title(f"{material} {d * 100:.0f} cm: {key}", fontsize=9)
            ax.set_xlabel("sole depth (cm)" if key != "drag" else "drag travel (cm)")
            ax.set_ylabel("force (N)")
            if r == 0 and k == 0:
                ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=90)
    plt.close(fig)
    return path
