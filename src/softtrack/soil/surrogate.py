"""A fast, stateful deformable-terrain surrogate behind the same SoilBackend interface as MPM.

Per environment a heightfield over the patch (1 cm cells by default) remembers the plastic
surface: footprints stay; the displaced volume is piled on the neighbouring cells or lost
(``pile_fraction``). Every colliding shape is sampled by points along its axis; each point
carries a contact patch of width 2r and its share of the shape's length. Forces per point:

- **Normal, loading/unloading** (Bekker 1956; Wong's unloading branch, Wong 2001
  "Theory of Ground Vehicles"): the soil yields along the Bekker curve
  p_y(s) = (k_c / b + k_phi) s^n at sinkage s below the original surface; below the
  current plastic surface the response is elastic with a stiffer modulus k_u (Pa/m):
  p = min(k_u * delta, p_y(s + delta)), and whenever the elastic pressure would exceed the
  yield curve the surface is pushed down (plastic flow). Lifting the foot therefore follows
  the steep elastic line back to zero pressure and leaves the footprint.
  Departure: the elastic layer replaces Wong's exponential unloading fit; it needs no
  per-point loading history.
- **Finite layer over the floor** (the slab method for a plastic layer squeezed between a rough
  indenter and a rigid base, Prandtl 1923 / Hill 1950 ch. VIII): friction on the base raises the
  mean pressure over a footing of half-width a on a layer of thickness H by the factor
  (H / 2 mu a)(exp(2 mu a / H) - 1) ~ 1 + mu a / H. The surrogate multiplies the Bekker yield
  pressure by 1 + L_f / (z - z_bed), z - z_bed the layer left under the point (at least
  ``FLOOR_GAP_MIN``), with the material's floor length L_f (mu a: the base's friction times the
  sole's half-width; 0 turns it off; the hand-set preset has it off). Measured reason: on a 6 cm
  bed MPM's foot carries 1.6x its 14 cm force at 2 cm sinkage and 2.3x at 4 cm, where a Bekker law
  without a floor carries the same.
- **Shear relaxation**: a pressed point that slips sideways shears the soil under it, which gives
  up its stored elastic stress: the elastic layer decays as exp(-slip / relax_K) and the relaxed
  volume flows aside (0 turns it off; the hand-set preset has it off). Measured reason: MPM's
  vertical force on a foot held at 7 cm in sand falls from 1,010 N to 363 N after 1 cm of sideways
  drag and to 60 N after 9 cm, where a Bekker-only surrogate keeps the full pressure (and so a
  shear drag four times MPM's).
- **Shear** (Janosi & Hanamoto 1961): tau = (c + p tan(phi)) (1 - exp(-j / K)) against the
  tangential velocity, j the tangential displacement accumulated by each sample point since
  it last came into contact (kept per point).
- **Lateral bulldozing / drag** (resistive force theory, Li, Zhang & Goldman 2013):
  horizontal stress alpha_lat * rho * g * z over the immersed side area, against the
  horizontal velocity, rate independent for sand. Departure: one scalar alpha per material
  instead of the angle-dependent RFT coefficient maps (orientation enters only through the
  immersed area of the sampled shape).
- **Viscous resistance and yield (mud)**: Bingham-like stress (tau_y + eta * |v| / h_v)
  over the contact area against the velocity (rate dependent; sand has eta = tau_y = 0).
- **Extraction resistance (mud suction)**: a point moving up below the current surface
  feels -c_suction * A (downward) while immersed.

The rigid bed floor and rocks stay MuJoCo contacts. Sand+mud strips use each material's
parameters per cell. Point forces become per-link wrenches through the same
``coupling.impulses_to_wrenches`` as MPM (the Warp kernel mirrors that one sum). Two
implementations of the same model: NumPy, vectorised over environments and sample points (no
Python loop per point or cell; the reference), and one Warp kernel per tick (the default:
compiled, one thread per environment; `surrogate_warp.py`).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from importlib import resources
from typing import Literal

import numpy as np

from softtrack.errors import InputError
from softtrack.hashing import sha256_parts
from softtrack.rotations import quat_apply, quat_to_matrix
from softtrack.soil.wrenches import CouplingError, check_finite, impulses_to_wrenches
from softtrack.terrain.geometry import PATCH_X, PATCH_Y

GRAVITY = 9.81
FLOOR_GAP_MIN = 0.001
"""Smallest layer thickness (m) the floor term divides by (a point 1 mm above the bed floor or closer)."""


@dataclass(frozen=True)
class SurrogateMaterial:
    """Surrogate parameters of one material (SI units); the calibration fits them to MPM."""
    density: float = 1600.0
    k_c: float = 0.0  # cohesive modulus (N/m^(n+1))
    k_phi: float = 2.0e6  # frictional modulus (N/m^(n+2))
    n: float = 1.0  # sinkage exponent
    k_unload: float = 2.0e7  # elastic (unloading) modulus, Pa/m
    cohesion: float = 0.0  # c (Pa)
    friction_angle: float = 0.64  # phi (rad), tan(phi) = 0.75 like the MPM friction parameter
    shear_K: float = 0.01  # Janosi-Hanamoto shear deformation modulus K (m)
    alpha_lateral: float = 10.0  # RFT-style horizontal coefficient (dimensionless)
    yield_stress: float = 0.0  # Bingham yield stress (Pa)
    viscosity: float = 0.0  # Pa s
    viscous_length: float = 0.02  # h_v (m): shear-layer thickness for eta * v / h_v
    suction: float = 0.0  # extraction stress (Pa) while immersed and moving up
    relax_K: float = 0.0  # slip length (m) over which sideways slip relaxes the elastic layer; 0: off
    floor_length: float = 0.0  # L_f (m): yield pressure x (1 + L_f / layer left under the point); 0: off


HANDSET_MATERIALS = {
    "sand": SurrogateMaterial(density=1600.0),
    "mud": SurrogateMaterial(density=1500.0, k_phi=8.0e5, friction_angle=0.0, alpha_lateral=2.0, yield_stress=300.0,
                             viscosity=100.0, suction=800.0),
}
MATERIAL_INDEX = {"none": 0, "sand": 1, "mud": 2}
SOIL_MATERIALS = ("sand", "mud")  # the soil rows of the parameter table, in MATERIAL_INDEX order
STIFFNESS_PARAMS = ("k_c", "k_phi", "k_unload")
"""The moduli a stiffness scale multiplies: the Bekker yield moduli and the elastic (unloading) modulus. Scaling all
three by one factor scales every pressure at a given penetration and leaves the plastic surface a given motion
leaves unchanged (the surface after flow is bottom + p_yield / k_unload)."""
DAMPING_PARAMS = ("yield_stress", "viscosity")
"""The rate terms a damping scale multiplies: the Bingham yield stress and viscosity (mud's velocity-dependent
resistance)."""
FRICTION_PARAMS = ("cohesion", "friction_angle")
"""What a friction scale f multiplies: the cohesion, and tan(friction_angle) (the angle becomes arctan(f tan phi)),
so the Janosi-Hanamoto shear (c + p tan phi)(1 - exp(-j / K)) scales by f."""
LATERAL_PARAMS = ("alpha_lateral",)
"""What a lateral scale multiplies: the RFT-style coefficient of the horizontal resistance on immersed sides."""
SCALE_KINDS = ("stiffness", "damping", "friction", "lateral")


def scale_material(m: "SurrogateMaterial", stiffness: float = 1.0, damping: float = 1.0, friction: float = 1.0,
                   lateral: float = 1.0) -> "SurrogateMaterial":
    """``m`` with its stiffness moduli (STIFFNESS_PARAMS) times ``stiffness``, its rate terms (DAMPING_PARAMS) times
    ``damping``, its shear strength (FRICTION_PARAMS) times ``friction`` and its lateral coefficient times
    ``lateral``; every other parameter unchanged (the x0.5 / x2 preset worlds and the MPC's model). None of them
    changes the heightfield a given motion leaves, only the forces."""
    import math
    from dataclasses import replace as _replace

    return _replace(m, **{k: getattr(m, k) * stiffness for k in STIFFNESS_PARAMS},
                    **{k: getattr(m, k) * damping for k in DAMPING_PARAMS},
                    cohesion=m.cohesion * friction,
                    friction_angle=m.friction_angle if friction == 1 else math.atan(friction * math.tan(m.friction_angle)),
                    alpha_lateral=m.alpha_lateral * lateral)
HANDSET_PRESET = "handset"
"""The hand-set parameters above (the default until 2026-12-17; every learning result before then ran on it)."""
REFERENCE_PRESET = "mpm_voxel0.01_v2"
"""The shipped preset fitted to the 1 cm MPM reference curves (`softtrack calibrate --reference`), with the
floor term; the default. `mpm_voxel0.01` is its 2026-12-15 predecessor without it (kept: tables cite it)."""


@dataclass(frozen=True)
class SurrogateConfig:
    """Surrogate soil settings."""
    cell: float = 0.01
    """Heightfield cell size (m)."""
    samples_per_shape: int = 5
    """Points along each collision shape's axis."""
    pile_fraction: float = 0.5
    """Share of the displaced volume piled on the 4 neighbouring cells; the rest is lost (compaction)."""
    preset: str = REFERENCE_PRESET
    """A shipped preset (`mpm_voxel0.01_v2`, the default: fitted to the 1 cm MPM reference; `handset`: the
    hand-set parameters, the default until 2026-12-17, also read under its old name `default` so older run
    directories resume unchanged) or a preset JSON file written by `softtrack calibrate`."""
    kernel: Literal["warp", "numpy"] = "warp"
    """`warp` (one compiled Warp kernel per tick, surrogate_warp.py) or `numpy` (the vectorised
    reference implementation of the same model; parity-tested to ~1e-14)."""


def shipped_presets() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files("softtrack").joinpath("data", "surrogate").iterdir()
                  if p.name.endswith(".json"))


def load_materials(preset: str) -> tuple[dict[str, SurrogateMaterial], dict]:
    """Material parameters of a preset and its provenance."""
    if preset in (HANDSET_PRESET, "default"):
        return dict(HANDSET_MATERIALS), {"preset": HANDSET_PRESET, "calibrated": False}
    from pathlib import Path

    path = Path(preset)
    if not path.is_file():
        name = preset if preset.endswith(".json") else f"{preset}.json"
        try:
            text = resources.files("softtrack").joinpath("data", "surrogate", name).read_text()
        except FileNotFoundError:
            raise InputError(f"unknown surrogate preset {preset!r}; use `handset`, a shipped preset "
                             f"({', '.join(shipped_presets())}) or a preset JSON file") from None
    else:
        text = path.read_text()
    try:
        doc = json.loads(text)
        mats = {k: SurrogateMaterial(**v) for k, v in doc["materials"].items()}
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise InputError(f"surrogate preset {preset}: not a preset file ({type(e).__name__}: {e}); "
                         "give one written by `softtrack calibrate`") from None
    return mats, {"preset": preset, **{k: v for k, v in doc.items() if k != "materials"}}


def sample_points(bodies, k: int):
    """Per body, local sample points (P, 3), radii (P,), lengths (P,) and the body index of each point."""
    pts, radii, lengths, owner = [], [], [], []
    for b_i, body in enumerate(bodies):
        for s in body.shapes:
            q = np.asarray(s.quat_wxyz, float)
            c = np.asarray(s.pos, float)
            if s.kind == "capsule":
                r, half = s.size
                axis = quat_apply(q, np.array([0.0, 0.0, 1.0]))
                u = np.linspace(-half, half, k)
                seg = 2 * half / k + (2 * r / k)
                for t in u:
                    pts.append(c + t * axis)
                    radii.append(r)
                    lengths.append(seg)
                    owner.append(b_i)
            elif s.kind == "sphere":
                pts.append(c)
                radii.append(s.size[0])
                lengths.append(2 * s.size[0])
                owner.append(b_i)
            elif s.kind == "box":
                hx, hy, hz = s.size
                for t in np.linspace(-hx, hx, k):
                    pts.append(c + quat_apply(q, np.array([t, 0.0, 0.0])))
                    radii.append(hz)
                    lengths.append(2 * hx / k)
                    owner.append(b_i)
    return np.array(pts), np.array(radii), np.array(lengths), np.array(owner)


class SurrogateSoil:
    """Vectorised heightfield soil for N environments (the SoilBackend of ``--soil surrogate``)."""

    name = "surrogate"
    needs_velocity = False  # point velocities come from finite differences of the sample points

    def __init__(self, worlds, bodies, cfg: SurrogateConfig = SurrogateConfig(), dt: float = 0.005, device: str = "cpu"):
        """``device``: the Warp device of the `warp` kernel (SoilConfig.device); only `cpu` has ever run here."""
        self.cfg, self.dt, self.worlds, self.bodies = cfg, dt, list(worlds), bodies
        self.n_envs, self.n_bodies = len(worlds), len(bodies)
        self.body_names = [b.name for b in bodies]
        self.materials, self.preset_info = load_materials(cfg.preset)
        self.tick = 0
        # heightfield over the (largest) patch, in each environment's tile frame
        px = worlds[0].patch_x if worlds else PATCH_X
        py = worlds[0].patch_y if worlds else PATCH_Y
        self.x0, self.y0 = px[0], py[0]
        self.nx = int(round((px[1] - px[0]) / cfg.cell))
        self.ny = int(round((py[1] - py[0]) / cfg.cell))
        self.offset = np.array([[w.origin_xy[0], w.origin_xy[1], 0.0] for w in worlds])
        self.bed = np.array([w.bed.bottom_z for w in worlds])
        self.mat = np.zeros((self.n_envs, self.nx, self.ny), np.int8)
        for e, w in enumerate(worlds):
            self.mat[e] = self._material_map(w)
        self.surface0 = np.zeros((self.n_envs, self.nx, self.ny))
        self.height = self.surface0.copy()
        self.local_pts, self.radii, self.lengths, self.owner = sample_points(bodies, cfg.samples_per_shape)
        self._params = self._parameter_table()
        self._param_names = list(self._params)
        self._param_rows = np.stack([self._params[k] for k in self._param_names], axis=1)  # (n_mat, n_params)
        self.prev_points = None
        self.fresh = np.ones(self.n_envs, bool)
        self.shear_j = np.zeros((self.n_envs, len(self.owner)))
        self.elastic = np.zeros((self.n_envs, len(self.owner)))  # per-point elastic penetration (relax_K > 0)
        self.wrench = np.zeros((self.n_envs, self.n_bodies, 6))
        self.force_norm = np.zeros((self.n_envs, self.n_bodies))
        self.groups: np.ndarray | None = None  # per world its parameter group (set_world_materials), or None
        self.keep_parts = False  # numpy kernel: keep each point's force by the terms a scale multiplies (force_parts)
        self.force_parts: dict[str, np.ndarray] | None = None
        self._warp = None
        if cfg.kernel == "warp":
            from softtrack.soil.surrogate_warp import PARAMS, WarpStep

            if tuple(SurrogateMaterial.__dataclass_fields__) != PARAMS:
                raise RuntimeError("surrogate parameter order changed; update surrogate_warp.PARAMS")
            self._warp = WarpStep(self, device)
        elif cfg.kernel != "numpy":
            raise ValueError(f"unknown surrogate kernel {cfg.kernel!r}; choose numpy or warp")

    def _material_map(self, w) -> np.ndarray:
        """Material index per heightfield cell of one world (0: apron, rock or rigid strip)."""
        cell = self.cfg.cell
        xc = self.x0 + (np.arange(self.nx) + 0.5) * cell
        yc = self.y0 + (np.arange(self.ny) + 0.5) * cell
        out = np.zeros((self.nx, self.ny), np.int8)
        for s in w.strips:
            if s.material in ("sand", "mud"):
                out[(xc >= s.x0) & (xc < s.x1)] = MATERIAL_INDEX[s.material]
        X, Y = np.meshgrid(xc, yc, indexing="ij")
        for r in w.rocks:
            out[(np.abs(X - r.cx) <= r.hx) & (np.abs(Y - r.cy) <= r.hy)] = 0
        return out

    def retile(self, i: int, spec) -> None:
        """World ``i`` moves to another tile (its origin, strips, rocks, bed); call ``reset([i])`` next."""
        if (tuple(spec.patch_x), tuple(spec.patch_y)) != (tuple(self.worlds[i].patch_x), tuple(self.worlds[i].patch_y)):
            raise ValueError("a surrogate world cannot change its patch size")
        self.worlds[i] = spec
        self.offset[i] = [spec.origin_xy[0], spec.origin_xy[1], 0.0]
        self.bed[i] = spec.bed.bottom_z
        self.mat[i] = self._material_map(spec)
        if self.groups is not None:
            self._group_rows([i])
        if self._warp is not None:
            self._warp.update_worlds()

    def set_materials(self, materials: dict[str, SurrogateMaterial]) -> None:
        """Replace material parameters (the calibration's trial values)."""
        self.materials = dict(materials)
        self._params = self._parameter_table()
        self._param_names = list(self._params)
        self._param_rows = np.stack([self._params[k] for k in self._param_names], axis=1)
        if getattr(self, "_warp", None) is not None:
            self._warp.set_parameters(self._param_rows)

    def set_world_materials(self, groups, materials: list[dict[str, "SurrogateMaterial"]]) -> None:
        """Per-world materials: world ``w`` takes ``materials[groups[w]]`` (its sand and mud). The parameter table
        gets two soil rows per group and each world's material map points at its group's rows, so one kernel
        launch steps worlds of different soils (the MPC's per-robot model, its robust set). Call again with new
        values as often as needed (same groups: the table is updated in place)."""
        groups = np.asarray(groups, np.int64)
        if groups.shape != (self.n_envs,) or len(materials) <= (groups.max() if len(groups) else -1):
            raise ValueError(f"groups must give each of the {self.n_envs} worlds a group of the {len(materials)} given")
        rows = [self._param_rows[0]]
        keys = list(SurrogateMaterial.__dataclass_fields__)
        for mats in materials:
            for name in SOIL_MATERIALS:
                m = mats.get(name, SurrogateMaterial())
                rows.append(np.array([float(getattr(m, k)) for k in keys]))
        table = np.stack(rows)
        regroup = self.groups is None or not np.array_equal(self.groups, groups)
        if regroup:
            base = self._base_materials()
            if len(table) > np.iinfo(np.int8).max and self.mat.dtype == np.int8:
                self.mat = self.mat.astype(np.int16)
            self.groups = groups
            self.mat[...] = base
            self._group_rows(range(self.n_envs))
        self._param_rows = table
        self._param_names = keys
        self.materials = {k: v for k, v in materials[0].items()}  # describe(): the first group's
        if self._warp is not None:
            self._warp.set_parameters(table)
            if regroup:
                self._warp.update_worlds()

    def _base_materials(self) -> np.ndarray:
        """The material map with group offsets removed (1 sand, 2 mud, 0 none)."""
        if self.groups is None:
            return self.mat.copy()
        return np.where(self.mat > 0, (self.mat - 1) % len(SOIL_MATERIALS) + 1, 0).astype(self.mat.dtype)

    def _group_rows(self, worlds) -> None:
        """Point worlds' material maps (holding base indices) at their group's rows."""
        for w in worlds:
            m = self.mat[w]
            m[m > 0] += len(SOIL_MATERIALS) * int(self.groups[w])

    def _parameter_table(self) -> dict[str, np.ndarray]:
        keys = [f.name for f in SurrogateMaterial.__dataclass_fields__.values()]
        # row 0 ("none": apron, rock, rigid strip) holds harmless defaults; its forces are masked out
        table = {k: np.full(len(MATERIAL_INDEX), float(getattr(SurrogateMaterial(), k))) for k in keys}
        for name, idx in MATERIAL_INDEX.items():
            if name in self.materials:
                for k in keys:
                    table[k][idx] = getattr(self.materials[name], k)
        return table

    # ---- the SoilBackend protocol ------------------------------------------------------------
    def step(self, links, collider_mass=None) -> np.ndarray:
        """Point forces from the current link poses; velocities by finite differences of the points."""
        N, dt = self.n_envs, self.dt
        if not (np.isfinite(links.pos).all() and np.isfinite(links.quat).all()):  # one test, detail on failure
            for e in range(N):
                check_finite("link position input", links.pos[e], self.body_names, self.tick, env=e)
                check_finite("link orientation input", links.quat[e], self.body_names, self.tick, env=e)
        if self._warp is not None:
            W, _ = self._warp.step(links.pos, links.quat)
            self.fresh[:] = False
            return self._finish(W)
        o = self.owner
        local_pos = links.pos - self.offset[:, None, :]
        R = quat_to_matrix(links.quat)  # (N, B, 3, 3), once per tick
        pts = local_pos[:, o] + np.einsum("npij,pj->npi", R[:, o], self.local_pts)
        vel = np.zeros_like(pts) if self.prev_points is None else (pts - self.prev_points) / dt
        vel[self.fresh] = 0.0  # first tick after a reset: no previous points
        self.fresh[:] = False
        self.prev_points = pts
        forces = self.point_forces(pts, vel)
        com_local = np.array([b.com for b in self.bodies])
        com = local_pos + np.einsum("nbij,bj->nbi", R, com_local)
        nb = N * self.n_bodies
        body = (np.arange(N)[:, None] * self.n_bodies + o[None]).reshape(-1)
        W = impulses_to_wrenches(forces.reshape(-1, 3) * dt, pts.reshape(-1, 3), body,
                                 com.reshape(-1, 3), dt, nb).reshape(N, self.n_bodies, 6)
        return self._finish(W)

    def _finish(self, W: np.ndarray) -> np.ndarray:
        N = self.n_envs
        if not np.isfinite(W).all():
            for e in range(N):
                check_finite("returned wrench", W[e], self.body_names, self.tick, env=e)
        self.wrench = W
        self.force_norm = np.sqrt(np.einsum("nbi,nbi->nb", W[..., :3], W[..., :3]))
        self.tick += 1
        return W

    def point_forces(self, pts: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """Forces (N, P, 3) on sample points at pts (tile frame) moving with vel; updates the heightfield."""
        N, P = pts.shape[:2]
        cell = self.cfg.cell
        ix = np.floor((pts[..., 0] - self.x0) / cell).astype(np.int64)
        iy = np.floor((pts[..., 1] - self.y0) / cell).astype(np.int64)
        inside = (ix >= 0) & (ix < self.nx) & (iy >= 0) & (iy < self.ny)
        ixc, iyc = np.minimum(np.maximum(ix, 0), self.nx - 1), np.minimum(np.maximum(iy, 0), self.ny - 1)
        env = np.broadcast_to(np.arange(N)[:, None], (N, P))
        mat = np.where(inside, self.mat[env, ixc, iyc], 0)
        surf = self.height[env, ixc, iyc]
        r = self.radii[None]
        bottom = pts[..., 2] - r
        delta = surf - bottom  # elastic penetration below the current plastic surface
        contact = (mat > 0) & (delta > 0)
        rows = self._param_rows[mat]  # one gather of every parameter: (N, P, n_params)
        prm = {k: rows[..., j] for j, k in enumerate(self._param_names)}
        width = 2 * r
        area = width * self.lengths[None]
        sink = np.maximum(self.surface0[env, ixc, iyc] - bottom, 0.0)  # below the original surface
        p_yield = (prm["k_c"] / width + prm["k_phi"]) * sink ** prm["n"]
        # finite layer over the rigid bed floor: the squeezed layer stiffens as it thins (module docstring)
        p_yield = p_yield * (1.0 + prm["floor_length"] / np.maximum(bottom - self.bed[:, None], FLOOR_GAP_MIN))
        v_h = vel[..., :2]
        speed_h = np.sqrt(np.einsum("npi,npi->np", v_h, v_h))
        # shear relaxation (relax_K > 0): the elastic penetration a point carries grows only by its own
        # downward motion and decays with its sideways slip; soil met above that (sideways) is pushed
        # aside, not compressed
        relaxing = contact & (prm["relax_K"] > 0)
        admissible = (self.elastic * np.exp(-speed_h * self.dt / np.maximum(prm["relax_K"], 1e-9))
                      + np.maximum(-vel[..., 2], 0.0) * self.dt)
        pushed = relaxing & (delta > admissible)
        delta = np.where(pushed, admissible, delta)
        p_el = prm["k_unload"] * np.maximum(delta, 0.0)
        p = np.where(contact, np.minimum(p_el, p_yield), 0.0)
        # plastic flow: the surface follows the point down where the yield curve caps the pressure
        flow = contact & (p_el > p_yield)
        new_surf = np.where(flow, bottom + p_yield / np.maximum(prm["k_unload"], 1e-9),
                            np.where(pushed, bottom + delta, surf))
        flow = flow | pushed
        new_surf = np.maximum(new_surf, self.bed[:, None])  # never below the rigid bed
        self.elastic = np.where(relaxing, np.maximum(new_surf - bottom, 0.0), 0.0)
        self._deform(env, ixc, iyc, surf, new_surf, flow)
        Fz = p * area
        # immersed: the point is below the original surface inside soil (walls of its footprint around it)
        immersed = (mat > 0) & (sink > 0)
        depth = np.where(immersed, sink, 0.0)
        dir_h = np.divide(v_h, speed_h[..., None], out=np.zeros_like(v_h), where=speed_h[..., None] > 1e-9)
        # Janosi-Hanamoto shear (rate form) under the pressed patch, against the horizontal motion
        self.shear_j = np.where(contact, self.shear_j + speed_h * self.dt, 0.0)
        shear = (prm["cohesion"] + p * np.tan(prm["friction_angle"])) * (
            1 - np.exp(-self.shear_j / np.maximum(prm["shear_K"], 1e-9))) * area
        # RFT-style lateral resistance on the immersed side area, rate independent
        lateral = prm["alpha_lateral"] * prm["density"] * GRAVITY * depth * np.minimum(depth, 2 * r) * self.lengths[None]
        shear_h = -dir_h * np.where(contact, shear, 0.0)[..., None]
        lateral_h = -dir_h * np.where(speed_h > 1e-9, lateral, 0.0)[..., None]
        F_h = shear_h + lateral_h
        # Bingham viscous resistance (mud) against the full velocity while immersed
        speed = np.sqrt(np.einsum("npi,npi->np", vel, vel))
        visc = np.where(immersed, (prm["yield_stress"] * np.tanh(speed / 0.01)
                                   + prm["viscosity"] * speed / prm["viscous_length"]) * area, 0.0)
        v_dir = np.divide(vel, speed[..., None], out=np.zeros_like(vel), where=speed[..., None] > 1e-9)
        F = np.concatenate([F_h, Fz[..., None]], axis=-1) - v_dir * visc[..., None]
        # extraction resistance (mud suction) while immersed and moving up
        suction = np.where(immersed & (vel[..., 2] > 0), prm["suction"] * area, 0.0)
        F[..., 2] -= suction
        if self.keep_parts:  # each point's force by the terms a scale multiplies (scale_material), 3-vectors
            zero = np.zeros_like(Fz)
            self.force_parts = {"stiffness": np.stack([zero, zero, Fz], axis=-1), "damping": -v_dir * visc[..., None],
                                "friction": np.concatenate([shear_h, zero[..., None]], axis=-1),
                                "lateral": np.concatenate([lateral_h, zero[..., None]], axis=-1),
                                "rest": np.stack([zero, zero, -suction], axis=-1), "material": mat}
        return F

    def _deform(self, env, ix, iy, old, new, mask) -> None:
        """Lower the surface where the soil flowed; pile a share of the displaced volume on 4 neighbours."""
        if not mask.any():
            return
        e, i, j = env[mask], ix[mask], iy[mask]
        target = new[mask]
        before = self.height[e, i, j].copy()
        np.minimum.at(self.height, (e, i, j), target)
        dv = np.maximum(before - self.height[e, i, j], 0.0)
        share = self.cfg.pile_fraction * dv / 4
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            ii, jj = np.clip(i + di, 0, self.nx - 1), np.clip(j + dj, 0, self.ny - 1)
            np.add.at(self.height, (e, ii, jj), share)

    def contact_force(self) -> np.ndarray:
        return self.force_norm

    def surface_window(self, i: int, lo_xy: np.ndarray, n: int, cell: float) -> np.ndarray:
        """SoilBackend.surface_window: the heightfield's lowest cell per square (its own cells are finer)."""
        k = max(1, int(round(cell / self.cfg.cell)))
        if abs(k * self.cfg.cell - cell) > 1e-9:
            raise ValueError(f"surface squares of {cell} m are not a multiple of the heightfield's {self.cfg.cell} m cells")
        lo = np.asarray(lo_xy, float) - self.offset[i, :2]
        # a corner on a cell boundary up to rounding (a patch corner from the tile origin) starts at that cell
        i0 = int(np.floor((lo[0] - self.x0) / self.cfg.cell + 1e-6))
        j0 = int(np.floor((lo[1] - self.y0) / self.cfg.cell + 1e-6))
        out = np.full((n * k, n * k), np.nan)
        a0, a1 = max(i0, 0), min(i0 + n * k, self.nx)
        b0, b1 = max(j0, 0), min(j0 + n * k, self.ny)
        if a1 > a0 and b1 > b0:
            h = np.where(self.mat[i, a0:a1, b0:b1] > 0, self.height[i, a0:a1, b0:b1], np.nan)
            out[a0 - i0:a1 - i0, b0 - j0:b1 - j0] = h
        blocks = out.reshape(n, k, n, k)
        empty = np.isnan(blocks).all(axis=(1, 3))  # no material in the square
        low = np.where(np.isnan(blocks), np.inf, blocks).min(axis=(1, 3))
        return np.where(empty, np.nan, low)

    def reset(self, env_ids) -> None:
        for e in np.atleast_1d(env_ids):
            self.height[e] = self.surface0[e]
            self.wrench[e] = 0.0
            self.force_norm[e] = 0.0
            self.fresh[e] = True
            self.shear_j[e] = 0.0
            self.elastic[e] = 0.0

    _STATE = ("height", "wrench", "force_norm", "fresh", "shear_j", "elastic", "prev_points", "tick", "offset", "mat",
              "bed")

    def snapshot(self) -> dict:
        """The mutable soil state (exact resume of a training run)."""
        import copy

        return {k: copy.deepcopy(getattr(self, k)) for k in self._STATE}

    def restore(self, snap: dict) -> None:
        import copy

        for k in self._STATE:
            if k not in snap:  # a snapshot from before the state had this entry (elastic: zero then)
                cur = getattr(self, k)
                if isinstance(cur, np.ndarray):
                    cur[...] = 0.0
                continue
            cur, new = getattr(self, k), snap[k]
            if isinstance(cur, np.ndarray) and isinstance(new, np.ndarray) and cur.shape == new.shape:
                cur[...] = new  # in place: with the Warp kernel these arrays are views of its buffers
            else:
                setattr(self, k, copy.deepcopy(new))
        if self._warp is not None:
            self._warp.update_worlds()

    def replica(self, copies: int) -> "SurrogateSoil":
        """A new soil holding ``copies`` copies of every world of this one (world ``c * n + i`` is a copy
        of world ``i``), with the same settings and materials; fill it with ``load_from`` (the
        planner's trial environments)."""
        out = SurrogateSoil(self.worlds * copies, self.bodies, self.cfg, self.dt,
                            device=getattr(self._warp, "device", "cpu") if self._warp is not None else "cpu")
        out.set_materials(self.materials)
        return out

    def load_from(self, src: "SurrogateSoil") -> None:
        """Every copy of world i takes the exact state of ``src``'s world i (heightfield, shear and
        elastic state, previous sample points, fresh flags, last wrenches), and its tile when ``src``
        moved one: the next step of each copy is bit-identical to ``src``'s."""
        n, c = src.n_envs, self.n_envs // max(src.n_envs, 1)
        if c * n != self.n_envs:
            raise ValueError(f"{self.n_envs} worlds are not copies of {n}")
        moved = not (np.array_equal(self.offset[:n], src.offset) and np.array_equal(self.bed[:n], src.bed)
                     and all(a is b for a, b in zip(self.worlds[:n], src.worlds)))
        if moved:
            self.worlds = list(src.worlds) * c
            self.offset[...] = np.tile(src.offset, (c, 1))
            self.bed[...] = np.tile(src.bed, c)
            self.mat.reshape(c, n, *self.mat.shape[1:])[...] = src._base_materials()
            if self.groups is not None:
                self._group_rows(range(self.n_envs))
            if self._warp is not None:
                self._warp.update_worlds()
        for k in ("height", "shear_j", "elastic", "fresh", "wrench", "force_norm"):
            dst = getattr(self, k)
            dst.reshape(c, n, *dst.shape[1:])[...] = getattr(src, k)
        if src.prev_points is None:
            self.prev_points = None
        elif self.prev_points is None or self.prev_points.shape[1:] != src.prev_points.shape[1:]:
            self.prev_points = np.tile(src.prev_points, (c, 1, 1))
        else:
            self.prev_points.reshape(c, n, *self.prev_points.shape[1:])[...] = src.prev_points
        self.tick = src.tick

    def world_digest(self, env: int) -> str:
        # no copy: rows of C arrays; the elastic state enters only where it is in use (relax_K > 0)
        parts = [np.ascontiguousarray(self.height[env]).data, np.ascontiguousarray(self.shear_j[env]).data]
        if self.elastic[env].any():
            parts.append(np.ascontiguousarray(self.elastic[env]).data)
        return sha256_parts(tuple(parts))

    def world_digests(self, envs) -> list[str]:
        return [self.world_digest(e) for e in envs]

    def particles_finite(self) -> bool:
        return bool(np.isfinite(self.height).all())

    def describe(self) -> dict:
        return {"backend": "surrogate", "config": asdict(self.cfg), "preset": self.preset_info,
                "materials": {k: asdict(v) for k, v in self.materials.items()},
                "heightfield_cells": [self.nx, self.ny], "sample_points": int(len(self.owner)),
                "collider_bodies": self.body_names, "worlds": self.n_envs}


__all__ = ["SurrogateSoil", "SurrogateConfig", "SurrogateMaterial", "HANDSET_MATERIALS", "HANDSET_PRESET", "REFERENCE_PRESET",
           "CouplingError"]
