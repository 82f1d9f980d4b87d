"""Newton implicit-MPM soil: one independent material world per environment in one solver.

Each world holds its tile's patch particles (terrain particle layout, sand/mud strips, rock
particles omitted), the tile's rigid parts as static colliders (bed floor raised by the
depth helper, the pit walls of the aprons, rock boxes) and one dynamic collider body per
host link that can touch the material, posed every tick from the host. The solver runs
with ``separate_worlds`` so all environments share one solve (report section 3 stepped its
worlds sequentially). The coupling follows report section 4.3 (see ``softtrack.soil.coupling``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Annotated, Literal

import numpy as np
import tyro

from softtrack.hashing import sha256_parts
from softtrack.soil.backend import ColliderBody, LinkStates, WorldSpec
from softtrack.soil.materials import material, read_back
from softtrack.soil.wrenches import (
    CouplingError,
    check_finite,
    free_velocity,
    impulses_to_wrenches,
    world_inverse_inertia,
)
from softtrack.terrain.geometry import particle_layout

WALL_THICKNESS_M = 0.20  # pit walls as boxes this thick around the patch

# The string options' accepted values, as newton 1.8 spells them (newton/_src/solvers/implicit_mpm/
# solver_implicit_mpm.py: _RheologySolverName, _MPM*BasisName and SolverImplicitMPM.Config's Literal fields).
# Newton also takes any "picN" basis (and a solver sequence); the command line offers the named values.
RheologySolver = Literal["auto", "gs", "gauss-seidel", "gs-soa", "gauss-seidel-soa", "gs-batched",
                         "gauss-seidel-batched", "jacobi", "cg", "conjugate-gradient", "cr", "conjugate-residual",
                         "gmres", "generalized-minimal-residual"]
StrainBasis = Literal["P0", "P1d", "Q1", "Q1d", "pic", "pic8", "pic27"]
VelocityBasis = Literal["Q1", "B2", "B3"]
ColliderBasis = Literal["Q1", "S2", "pic", "pic8", "pic27"]


@dataclass(frozen=True)
class MPMConfig:
    """Newton implicit-MPM settings; defaults are the report's (section 4.2)."""
    voxel: Annotated[float, tyro.conf.arg(name="voxel", prefix_name=False)] = 0.02
    """Grid voxel size h (m); particles at target spacing h/2. The report's 0.02 needs a GPU; a CPU
    affords 0.08 in closed loop, 0.04 and finer in the probes."""
    solver: RheologySolver = "auto"
    """Rheology (stress) solver: auto (the report's) picks gs (Gauss-Seidel) for the Q1 velocity basis and
    gs-batched for B2/B3; a short name (gs, gs-soa, gs-batched, cg, cr, gmres) is its long name's solver."""
    warmstart_mode: Literal["none", "auto", "particles", "grid", "smoothed"] = "auto"
    """Warm start of the rheology solve from the last step's stress: auto (the report's) keeps it on the
    particles for P1d/Q1d strain bases, on the grid otherwise; or particles, grid, smoothed (linear on the grid),
    none (a cold start)."""
    max_iterations: int = 50
    """Most rheology-solver iterations per material step (the report's 50; Newton's own default is 250)."""
    tolerance: float = 1.0e-4
    """Convergence tolerance of the rheology solver (the report's 1e-4)."""
    grid_type: Literal["sparse", "dense", "fixed"] = "sparse"
    """sparse (the report's), dense or fixed (CPU profile)."""
    grid_padding: int = 0
    """Empty cells added around the particles when the grid is allocated (the report's 0; the CPU profile's
    fixed grid, and a sparse grid run on the CPU as fixed, use at least 2)."""
    transfer_scheme: Literal["apic", "pic"] = "apic"
    """Particle-grid transfer: apic (affine PIC, carries each particle's velocity gradient; the report's) or pic."""
    integration_scheme: Literal["pic", "gimp"] = "pic"
    """Shape-function support: pic (particles as points; the report's) or gimp (each particle's cube, at most
    one voxel wide, integrated over the grid cells it overlaps)."""
    strain_basis: StrainBasis = "P0"
    """Strain (stress) basis: P0 (constant per cell; the report's), P1d or Q1d (discontinuous linear), Q1
    (trilinear), or per particle: pic, picN (at most N points per cell)."""
    velocity_basis: VelocityBasis = "Q1"
    """Velocity basis: Q1 (trilinear; the report's), B2 or B3 (quadratic or cubic B-spline)."""
    collider_basis: ColliderBasis = "S2"
    """Collider basis: S2 (quadratic serendipity; the report's), Q1 (trilinear), or per particle: pic, picN
    (at most N points per cell)."""
    collider_velocity_mode: Literal["forward", "backward"] = "forward"
    """Collider velocity the material sees: forward (the body's current velocity; the report's) or backward
    (from its position at the previous step)."""
    critical_fraction: float = 0.0
    """Particle fraction, in [0, 1], under which the yield surface collapses (the report's 0)."""
    air_drag: float = 1.0
    """Numerical drag of the background air (Newton's air_drag; the report's 1)."""
    separate_worlds: bool = True
    """One isolated material world per environment inside one solve (with --mpm.solve joint)."""
    solve: Literal["joint", "per-world"] = "joint"
    """joint: every environment's world in one batched Newton solve (per-world costs about 1.2x it for four worlds
    on this CPU; no GPU has run either). Its rheology solver stops when all worlds together meet the tolerance,
    and a model rebuild restarts every world's warm start, so a world's numbers depend slightly on its
    neighbours. per-world: one solver per world, stepped in turn (the report's
    section 3: worker worlds one by one), so a world's numbers are the same whatever runs beside it."""
    collider_mass: Literal["isolated", "articulated"] = "isolated"
    """`isolated` link mass/inertia (the report's approximation) or `articulated` effective mass."""
    collider_margin_m: float = 0.0
    """Signed offset (m) of the robot's collider surfaces as the material sees them (Newton's shape margin):
    negative moves the contact inward, 0 (the report's) leaves it. The probes measure onset at h/4 above
    the surface at every voxel; -h/4 asks whether an offset removes it."""
    particles_per_voxel: int = 2
    """Particles per voxel along each axis: 2 (target spacing h/2, the report's) or 3 (h/3, 3.4x the particles)."""
    graph: Literal["auto", "on", "off"] = "auto"
    """CUDA graph capture of the material step: auto (on where Newton allows it: a CUDA device with its memory
    pool and conditional graphs, a fixed grid or a rebuildable sparse grid; off on the CPU), on (refused where
    it cannot run), off. Built to Newton's documented conditions; never run (no GPU has been lent)."""
    max_active_cells: int = 0
    """Reserved active grid cells over all worlds (Newton's max_active_cell_count): positive makes a sparse
    grid rebuildable in place (what graph capture needs); 0: allocated per step, except that graph capture
    on a sparse grid reserves one cell per particle (the most there can be), noted in config_notes."""

    def newton_config(self):
        from newton.solvers import SolverImplicitMPM

        c = SolverImplicitMPM.Config()
        for k in ("solver", "warmstart_mode", "max_iterations", "tolerance", "grid_type", "grid_padding",
                  "transfer_scheme", "integration_scheme", "strain_basis", "velocity_basis", "collider_basis",
                  "collider_velocity_mode", "critical_fraction", "air_drag", "separate_worlds"):
            setattr(c, k, getattr(self, k))
        c.voxel_size = self.voxel
        c.max_active_cell_count = self.max_active_cells if self.max_active_cells > 0 else -1
        return c


def for_device(cfg: MPMConfig, device: str) -> tuple[MPMConfig, list[str]]:
    """The settings that can run on ``device``, and a note for every change made."""
    from dataclasses import replace

    notes = []
    if not device.startswith("cuda") and cfg.grid_type == "sparse":
        # newton 1.8 builds multi-world sparse (NanoVDB) grids only on CUDA
        cfg = replace(cfg, grid_type="fixed", grid_padding=max(cfg.grid_padding, 2))
        notes.append("grid_type sparse needs CUDA in newton 1.8: using fixed (grid_padding >= 2) on the CPU")
    return cfg, notes


def graph_capture(cfg: MPMConfig, device: str) -> tuple[bool, str]:
    """Whether the material step is captured as a CUDA graph on ``device``, and why (Newton's conditions:
    CUDA, an enabled memory pool, conditional graph support, a fixed or rebuildable sparse grid)."""
    if cfg.graph == "off":
        return False, "graph capture off (--mpm.graph off)"
    why = None
    if not device.startswith("cuda"):
        why = "graph capture needs a CUDA device"
    elif cfg.grid_type == "dense":
        why = "graph capture needs a fixed or sparse grid, not dense"
    elif cfg.grid_type == "sparse" and cfg.grid_padding != 0:
        why = "graph capture on a sparse grid needs --mpm.grid-padding 0 (a rebuildable grid)"
    else:
        import warp as wp

        if not wp.is_mempool_enabled(device):
            why = f"graph capture needs Warp's memory pool on {device}"
        elif not wp.is_conditional_graph_supported():
            why = "graph capture needs conditional CUDA graphs (CUDA driver and toolkit 12.4 or later)"
    if why is None:
        return True, f"graph capture on ({cfg.graph})"
    if cfg.graph == "on":
        from softtrack.errors import InputError

        raise InputError(f"--mpm.graph on: {why}")
    return False, f"{why}: off"


def cpu_profile(voxel: float = 0.08) -> MPMConfig:
    """Coarse voxel on a fixed grid: what a 2-core CPU can step in tests (docs/engine-facts.md §4 timings)."""
    return MPMConfig(voxel=voxel, grid_type="fixed", grid_padding=2)


def static_boxes(spec: WorldSpec):
    """The tile's rigid parts as the material sees them (same boxes as the host's contacts)."""
    from softtrack.terrain.rigid import rigid_boxes

    x0, x1 = spec.patch_x
    y0, y1 = spec.patch_y
    t = WALL_THICKNESS_M
    return rigid_boxes(spec.origin_xy, spec.strips, spec.rocks, spec.bed, spec.patch_x, spec.patch_y,
                       outer_lo=(x0 - t, y0 - t), outer_hi=(x1 + t, y1 + t))


def _xyzw(q_wxyz) -> list[float]:
    return [float(q_wxyz[1]), float(q_wxyz[2]), float(q_wxyz[3]), float(q_wxyz[0])]


class MPMSoil:
    """SoilBackend on Newton implicit MPM for N environments (one material world each)."""

    name = "mpm"

    def __init__(self, worlds: list[WorldSpec], bodies: list[ColliderBody], cfg: MPMConfig = MPMConfig(),
                 dt: float = 0.005, device: str = "cpu"):
        """``device``: the Warp device (SoilConfig.device); only `cpu` has ever run here."""
        from softtrack.soil.warp_runtime import init_warp

        wp = init_warp()
        import newton
        from newton.solvers import SolverImplicitMPM

        self.requested_cfg = cfg
        self.device = device
        cfg, self.config_notes = for_device(cfg, device)
        self.graph, note = graph_capture(cfg, device)
        if device.startswith("cuda") or cfg.graph == "on":  # the CPU path, as it was: no note
            self.config_notes.append(note)
        self.cfg, self.dt, self.worlds, self.bodies = cfg, dt, list(worlds), bodies
        self.n_envs, self.n_bodies = len(worlds), len(bodies)
        self.body_names = [b.name for b in bodies]
        self.tick = 0
        self.rebuilds = 0  # material-model rebuilds after a move to a tile of another layout
        self._newton, self._solver_cls, self._wp = newton, SolverImplicitMPM, wp
        self._build()

    def _build(self) -> None:
        """Build the Newton model and solver of every world from ``self.worlds``."""
        newton, SolverImplicitMPM, wp = self._newton, self._solver_cls, self._wp
        cfg, worlds, bodies = self.cfg, self.worlds, self.bodies
        b = newton.ModelBuilder()
        SolverImplicitMPM.register_custom_attributes(b)
        self.material_ranges: dict[str, list[tuple[int, int]]] = {"sand": [], "mud": []}
        self.world_particles: list[tuple[int, int]] = []
        self.body_index = np.zeros((self.n_envs, self.n_bodies), dtype=np.int64)
        self.particle_counts = []
        # each world lives in its own tile frame: the worlds are isolated, so they may overlap in
        # space, which keeps one compact grid instead of one spanning every tile of the map
        self.offset = np.array([[w.origin_xy[0], w.origin_xy[1], 0.0] for w in worlds])
        for e, spec in enumerate(worlds):
            spec = replace(spec, origin_xy=np.zeros(2))
            b.begin_world(label=f"env{e}")
            start = b.particle_count
            for strip in particle_layout(spec.strips, spec.rocks, spec.bed, cfg.voxel, patch_y=spec.patch_y,
                                         per_voxel=cfg.particles_per_voxel):
                mat = material(strip.material)
                pts = strip.positions()
                if spec.rocks:
                    inside = np.zeros(len(pts), bool)
                    for r in spec.rocks:
                        inside |= r.contains_xy(pts[:, :2])
                    pts = pts[~inside]
                pts = pts + np.array([spec.origin_xy[0], spec.origin_xy[1], 0.0])
                vol = float(np.prod(strip.spacing))
                n = len(pts)
                s0 = b.particle_count
                b.add_particles(pos=[wp.vec3(*p) for p in pts], vel=[wp.vec3(0.0, 0.0, 0.0)] * n,
                                mass=[mat.density * vol] * n, radius=[strip.radius] * n,
                                custom_attributes=mat.attributes(n))
                self.material_ranges[strip.material].append((s0, b.particle_count))
            self.world_particles.append((start, b.particle_count))
            self.particle_counts.append(b.particle_count - start)
            for box in static_boxes(spec):
                b.add_shape_box(-1, xform=wp.transform(wp.vec3(*box.centre), wp.quat_identity()),
                                hx=box.half[0], hy=box.half[1], hz=box.half[2])
            for k, body in enumerate(bodies):
                inertia = np.linalg.inv(_body_inverse_inertia(body))
                bid = b.add_body(xform=wp.transform(wp.vec3(0.0, 0.0, 5.0), wp.quat_identity()),
                                 com=wp.vec3(*body.com), inertia=wp.mat33(*inertia.ravel()), mass=body.mass,
                                 label=f"env{e}/{body.name}")
                for s in body.shapes:
                    xf = wp.transform(wp.vec3(*s.pos), wp.quat(*_xyzw(s.quat_wxyz)))
                    if s.kind == "capsule":
                        b.add_shape_capsule(bid, xform=xf, radius=s.size[0], half_height=s.size[1])
                    elif s.kind == "sphere":
                        b.add_shape_sphere(bid, xform=xf, radius=s.size[0])
                    elif s.kind == "box":
                        b.add_shape_box(bid, xform=xf, hx=s.size[0], hy=s.size[1], hz=s.size[2])
                    elif s.kind == "mesh":
                        verts, tris = s.mesh
                        b.add_shape_mesh(bid, xform=xf, mesh=newton.Mesh(np.array(verts, np.float32),
                                                                         np.array(tris, np.int32).ravel()))
                    else:
                        raise ValueError(f"collider shape {s.kind} of {body.name} is not supported")
                self.body_index[e, k] = bid
            b.end_world()
        if sum(self.particle_counts) == 0:
            raise ValueError("MPM soil needs at least one soil particle (ground-only tiles have none)")
        self.model = b.finalize(device=self.device)
        if cfg.collider_margin_m != 0.0:  # the robot's shapes only; walls, floor and rocks keep theirs
            margin = self.model.shape_margin.numpy()
            margin[self.model.shape_body.numpy() >= 0] = cfg.collider_margin_m
            self.model.shape_margin.assign(margin)
        ncfg = cfg.newton_config()
        if self.graph and cfg.grid_type == "sparse" and cfg.max_active_cells <= 0:
            # a rebuildable sparse grid needs a capacity: at most one active cell per particle
            ncfg.max_active_cell_count = b.particle_count
            note = f"sparse grid made rebuildable for graph capture: {b.particle_count} active cells reserved"
            if note not in self.config_notes:
                self.config_notes.append(note)
        self.solver = SolverImplicitMPM(self.model, ncfg)
        self._captured = None  # the CUDA graph of one material step (captured after an uncaptured warm-up step)
        self._warm = False
        # the collider mass given to MPM is the mass the free-velocity correction uses
        self.mass = np.array([body.mass for body in bodies])
        inv_I_body = np.stack([_body_inverse_inertia(body) for body in bodies])
        nb = self.model.body_count
        mass_all = np.zeros(nb, np.float32)
        invI_all = np.zeros((nb, 3, 3), np.float32)
        com_all = np.zeros((nb, 3), np.float32)
        for e in range(self.n_envs):
            mass_all[self.body_index[e]] = self.mass
            invI_all[self.body_index[e]] = inv_I_body
            com_all[self.body_index[e]] = [body.com for body in bodies]
        dev = self.device
        self.solver.setup_collider(model=self.model, body_mass=wp.array(mass_all, dtype=float, device=dev),
                                   body_inv_inertia=wp.array(invI_all, dtype=wp.mat33, device=dev),
                                   body_com=wp.array(com_all, dtype=wp.vec3, device=dev))
        self.state = self.model.state()
        self._state_arrays = {k for k, v in vars(self.state).items() if isinstance(v, wp.array)}  # not the step's own
        self.initial_q = self.state.particle_q.numpy().copy()
        self.initial_qd = self.state.particle_qd.numpy().copy()
        self.collider_body = self.solver.collider_body_index.numpy()
        self.world_of_body = {int(bid): (e, k) for e in range(self.n_envs) for k, bid in enumerate(self.body_index[e])}
        self._mass_now = np.broadcast_to(self.mass, (self.n_envs, self.n_bodies)).copy()
        self.wrench = np.zeros((self.n_envs, self.n_bodies, 6))
        self.force_norm = np.zeros((self.n_envs, self.n_bodies))

    def retile(self, i: int, spec: WorldSpec) -> None:
        """World ``i`` moves to another tile; call ``reset([i])`` next. A tile of the same layout in its
        own frame (every sand, mud and sand+mud tile) only moves the world's offset. A tile of another
        layout (rocks elsewhere) needs new particles and colliders: the whole Newton model is rebuilt
        (newton 1.8 cannot add or remove one world's particles) and the other worlds' particle
        positions and velocities are copied over unchanged; their solver warm start restarts."""
        old = self.worlds[i]
        self.worlds[i] = spec
        self.offset[i] = [spec.origin_xy[0], spec.origin_xy[1], 0.0]
        if _layout(old) == _layout(spec):
            return
        q, qd = self.state.particle_q.numpy(), self.state.particle_qd.numpy()
        keep = {e: (q[a:b].copy(), qd[a:b].copy()) for e, (a, b) in enumerate(self.world_particles) if e != i}
        wrench, force, mass = self.wrench.copy(), self.force_norm.copy(), self._mass_now.copy()
        self._build()
        q, qd = self.state.particle_q.numpy(), self.state.particle_qd.numpy()
        for e, (kq, kqd) in keep.items():
            a, b = self.world_particles[e]
            q[a:b], qd[a:b] = kq, kqd
        self.state.particle_q.assign(q)
        self.state.particle_qd.assign(qd)
        self.solver.reset(self.state)
        self.wrench, self.force_norm = wrench, force
        self._set_collider_mass(mass)
        self.rebuilds += 1

    # ---- the SoilBackend protocol ----------------------------------------------------------
    def step(self, links: LinkStates, inv_inertia_world: np.ndarray | None = None,
             collider_mass: np.ndarray | None = None) -> np.ndarray:
        """One material step: free-velocity-corrected link states in, per-link wrenches (N, B, 6) out.

        ``collider_mass`` (N, B), if given, replaces the links' isolated masses for this tick both
        in the material solve and in the free-velocity correction (they must be the same number),
        e.g. the articulated effective mass.
        """
        N, B, dt = self.n_envs, self.n_bodies, self.dt
        for name, arr in (("position", links.pos), ("orientation", links.quat), ("velocity", links.com_vel),
                          ("angular velocity", links.ang_vel)):
            for e in range(N):
                check_finite(f"link {name} input", arr[e], self.body_names, self.tick, env=e)
        if inv_inertia_world is None:
            inv_inertia_world = self.world_inverse_inertia(links.quat)
        if collider_mass is not None:
            self._set_collider_mass(np.broadcast_to(collider_mass, (N, B)))
        mass = self._mass_now
        v, w = free_velocity(links.com_vel.reshape(-1, 3), links.ang_vel.reshape(-1, 3), self.wrench.reshape(-1, 6),
                             mass.reshape(-1), inv_inertia_world.reshape(-1, 3, 3), dt)
        nb = self.model.body_count
        q = np.zeros((nb, 7), np.float32)
        qd = np.zeros((nb, 6), np.float32)
        idx = self.body_index.reshape(-1)
        local_pos = links.pos - self.offset[:, None, :]
        q[idx, :3] = local_pos.reshape(-1, 3)
        qw = links.quat.reshape(-1, 4)
        q[idx, 3:] = qw[:, [1, 2, 3, 0]]
        qd[idx, :3], qd[idx, 3:] = v, w
        self.state.body_q.assign(q)
        self.state.body_qd.assign(qd)
        self._material_step(dt)
        J, p, cid = (a.numpy() for a in self.solver.collect_collider_impulses(self.state))
        valid = (cid >= 0) & (cid < len(self.collider_body))
        body = np.full(len(cid), -1)
        body[valid] = self.collider_body[cid[valid]]
        com_world = self._com_world(LinkStates(local_pos, links.quat, links.com_vel, links.ang_vel))  # tile frame
        W = impulses_to_wrenches(J.astype(float), p.astype(float), body, com_world, dt, nb)
        out = W[self.body_index]  # (N, B, 6)
        for e in range(N):
            check_finite("returned wrench", out[e], self.body_names, self.tick, env=e)
        self.wrench = out
        self.force_norm = np.linalg.norm(out[..., :3], axis=-1)
        self.tick += 1
        return out

    def contact_force(self) -> np.ndarray:
        """Material force magnitude per environment and collider body (N, B), last tick."""
        return self.force_norm

    def reset(self, env_ids) -> None:
        """Rebuild only these environments' material worlds; clear their wrenches and forces."""
        wp = self._wp
        env_ids = np.atleast_1d(env_ids)
        q, qd = self.state.particle_q.numpy(), self.state.particle_qd.numpy()
        mask = np.zeros(self.model.world_count + 1, bool)
        for e in env_ids:
            a, b = self.world_particles[e]
            q[a:b], qd[a:b] = self.initial_q[a:b], self.initial_qd[a:b]
            mask[e] = True
            self.wrench[e] = 0.0
            self.force_norm[e] = 0.0
        self.state.particle_q.assign(q)
        self.state.particle_qd.assign(qd)
        if set(int(e) for e in env_ids) >= set(range(self.n_envs)):
            self.solver.reset(self.state)  # every world: a full reset (also the only kind a single world has)
        else:
            self.solver.reset(self.state, world_mask=wp.array(mask, dtype=wp.bool, device=self.device))

    # ---- exact resume: the particles, the solver's warm start and the coupling's last exchange -------------
    # What newton's implicit solver carries from one step to the next (newton 1.8, solver_implicit_mpm.py): the
    # state's arrays (particles, their APIC gradient, elastic strain, Jp, stress and transform, the collider
    # bodies) and its LastStepData: the stress and collider-impulse warm starts (fields on the grid) and the
    # colliders' previous poses. On a fixed grid those fields keep one geometry for the solver's life, so their
    # values are the whole of it; a dense or sparse grid is rebuilt around the particles every step (their bounds
    # are hidden state) and GIMP keeps a per-particle history keyed to the state object itself: those refuse.
    # Arrays the step makes on the state (collider_ids: one per active collider node) are left out: the next step
    # writes them before reading them. A restored soil steps before any reset, as every loop here does (a masked
    # reset clears warm starts on the nodes active at the last step).
    _WARM_FIELDS = ("ws_impulse_field", "ws_stress_field")
    _WARM_ARRAYS = ("body_q_prev", "impulse_keys", "impulse_nodes", "impulse_values")

    def _why_no_snapshot(self) -> str | None:
        if self.cfg.grid_type != "fixed":
            return (f"a {self.cfg.grid_type} grid is rebuilt around the particles every step (its bounds are state "
                    "newton does not expose); the fixed grid resumes")
        if self.cfg.integration_scheme == "gimp":
            return "GIMP's per-particle stress history is keyed to newton's state object"
        return None

    def snapshot(self) -> dict:
        """Everything a later material step depends on (exact resume on a fixed grid; others refuse)."""
        why = self._why_no_snapshot()
        if why is not None:
            raise NotImplementedError(f"MPM soil cannot snapshot its state for an exact resume ({why})")
        wp = self._wp
        arrays = {f"state.{k}": v.numpy().copy() for k, v in vars(self.state).items()
                  if isinstance(v, wp.array) and k in self._state_arrays}
        mpm_attrs = getattr(self.state, "mpm", None)
        if mpm_attrs is not None:
            arrays.update({f"mpm.{k}": v.numpy().copy() for k, v in vars(mpm_attrs).items() if isinstance(v, wp.array)})
        last = self.solver._last_step_data  # private in newton 1.8: the solver's memory of the last step
        for k in self._WARM_FIELDS:
            f = getattr(last, k)
            if f is not None:
                arrays[f"warm.{k}"] = f.dof_values.numpy().copy()
        for k in self._WARM_ARRAYS:
            a = getattr(last, k)
            if a is not None:
                arrays[f"warm.{k}"] = a.numpy().copy()
        return {"worlds": list(self.worlds), "offset": self.offset.copy(), "tick": self.tick, "rebuilds": self.rebuilds,
                "wrench": self.wrench.copy(), "force_norm": self.force_norm.copy(), "mass": self._mass_now.copy(),
                "arrays": arrays}

    def restore(self, snap: dict) -> None:
        """Back to ``snap`` (from this soil or a fresh one built with the same settings). A world on a tile of
        another layout than now rebuilds the model first, as ``retile`` does."""
        worlds = list(snap["worlds"])
        rebuild = [_layout(a) for a in worlds] != [_layout(b) for b in self.worlds]
        self.worlds = worlds
        self.offset = snap["offset"].copy()
        if rebuild:
            self._build()
        last = self.solver._last_step_data
        for name, value in snap["arrays"].items():
            part, k = name.split(".", 1)
            if part == "state":
                target = getattr(self.state, k, None)
            elif part == "mpm":
                target = getattr(self.state.mpm, k, None)
            else:
                target = getattr(last, k, None)
                target = target.dof_values if k in self._WARM_FIELDS and target is not None else target
            if target is None:
                raise ValueError(f"MPM resume point holds {name} but this solver has no such field: "
                                 "it was made with other settings")
            if value.shape[:target.ndim] != tuple(target.shape):  # a vec3 array's shape is (n,), its values' (n, 3)
                raise ValueError(f"MPM resume point: {name} holds {value.shape[:target.ndim]} values, this solver "
                                 f"{tuple(target.shape)}: it was made with other settings")
            target.assign(value)
        self.tick, self.rebuilds = snap["tick"], snap["rebuilds"]
        self.wrench, self.force_norm = snap["wrench"].copy(), snap["force_norm"].copy()
        self._set_collider_mass(snap["mass"])

    def world_digest(self, env: int) -> str:
        return self.world_digests([env])[0]

    def world_digests(self, envs) -> list[str]:
        """SHA256 of each listed world's particle positions and velocities (one read-back for all)."""
        q, qd = self.state.particle_q.numpy(), self.state.particle_qd.numpy()
        out = []
        for e in envs:
            a, b = self.world_particles[e]
            out.append(sha256_parts((q[a:b].tobytes(), qd[a:b].tobytes())))
        return out

    def surface_window(self, i: int, lo_xy: np.ndarray, n: int, cell: float) -> np.ndarray:
        """SoilBackend.surface_window: the highest particle of each square (the free surface as the
        particles carry it; a square below a sole shows the pit), NaN where the square holds none."""
        a, b = self.world_particles[i]
        q = self.state.particle_q.numpy()[a:b]
        lo = np.asarray(lo_xy, float) - self.offset[i, :2]
        ij = np.floor((q[:, :2] - lo) / cell).astype(np.int64)
        ok = (ij >= 0).all(axis=1) & (ij < n).all(axis=1)
        out = np.full(n * n, -np.inf)
        np.maximum.at(out, ij[ok, 0] * n + ij[ok, 1], q[ok, 2])
        out = out.reshape(n, n)
        reach = int(np.ceil(self.cfg.voxel / self.cfg.particles_per_voxel / cell))
        if reach > 1:  # squares finer than the particle spacing: an empty one takes its neighbours' top
            from scipy.ndimage import maximum_filter

            out = np.where(np.isfinite(out), out, maximum_filter(out, size=2 * reach - 1, mode="constant",
                                                                 cval=-np.inf))
        out[~np.isfinite(out)] = np.nan
        return out

    def particles_finite(self) -> bool:
        return bool(np.isfinite(self.state.particle_q.numpy()).all() and np.isfinite(self.state.particle_qd.numpy()).all())

    def describe(self) -> dict:
        cfg = asdict(self.cfg)
        return {"backend": "mpm", "engine": "newton.solvers.SolverImplicitMPM", "config": cfg, "solve": "joint",
                "requested_config": asdict(self.requested_cfg), "device": self.device, "config_notes": self.config_notes,
                "graph_capture": self.graph,
                "worlds": self.n_envs, "particles_per_world": self.particle_counts, "model_rebuilds": self.rebuilds,
                "collider_bodies": self.body_names, "collider_mass_kg": dict(zip(self.body_names, self.mass.tolist())),
                "materials": read_back(self.model, self.material_ranges)}

    # ---- helpers -----------------------------------------------------------------------------
    def _material_step(self, dt: float) -> None:
        """Newton's step, or the replay of its CUDA graph (captured once the first, uncaptured step has
        built the solver's lazily made inner graphs; a model rebuild starts over). Every input the
        graph reads (body states, collider masses) is written in place into the captured buffers."""
        if not self.graph:
            self.solver.step(self.state, self.state, None, None, dt)
            return
        wp = self._wp
        if not self._warm:
            self.solver.step(self.state, self.state, None, None, dt)
            self._warm = True
            return
        if self._captured is None:
            with wp.ScopedCapture(device=self.device) as capture:
                self.solver.step(self.state, self.state, None, None, dt)
            self._captured = capture.graph
        wp.capture_launch(self._captured)
        self.solver.check_sparse_grid_rebuild_status()  # a sparse grid past its reserved cells raises here

    def _set_collider_mass(self, mass: np.ndarray) -> None:
        """Write per-environment collider masses into the solver (Newton keeps them in its MPM model)."""
        if np.array_equal(mass, self._mass_now):
            return
        if not (np.isfinite(mass).all() and (mass > 0).all()):
            raise CouplingError(f"collider masses must be positive and finite, got {mass}")
        mm = self.solver._mpm_model  # private in newton 1.8: the array setup_collider stored
        arr = mm.collider_body_mass.numpy()
        arr[self.body_index] = mass
        mm.collider_body_mass.assign(arr)
        mm.notify_collider_changed(arr)
        self._mass_now = np.array(mass, dtype=float)

    def world_inverse_inertia(self, quat_wxyz: np.ndarray) -> np.ndarray:
        principal = np.array([b.inertia for b in self.bodies])
        iq = np.array([b.inertia_quat_wxyz for b in self.bodies])
        N = quat_wxyz.shape[0]
        return world_inverse_inertia(quat_wxyz.reshape(-1, 4), np.tile(principal, (N, 1)),
                                     np.tile(iq, (N, 1))).reshape(N, self.n_bodies, 3, 3)

    def _com_world(self, links: LinkStates) -> np.ndarray:
        from softtrack.rotations import quat_apply

        com_local = np.array([b.com for b in self.bodies])
        com = links.pos + quat_apply(links.quat, np.broadcast_to(com_local, links.pos.shape))
        out = np.zeros((self.model.body_count, 3))
        out[self.body_index.reshape(-1)] = com.reshape(-1, 3)
        return out


class PerWorldMPMSoil:
    """The SoilBackend of ``MPMSoil`` with one Newton solver per environment's world, stepped in turn
    (``--mpm.solve per-world``): each world meets the solver's tolerance on its own and rebuilds on its own,
    so a world's particles and forces are the same whatever other worlds run beside it."""

    name = "mpm"

    def __init__(self, worlds: list[WorldSpec], bodies: list[ColliderBody], cfg: MPMConfig = MPMConfig(),
                 dt: float = 0.005, device: str = "cpu"):
        if not worlds:
            raise ValueError("MPM soil needs at least one soil particle (ground-only tiles have none)")
        self.parts = [MPMSoil([w], bodies, cfg, dt=dt, device=device) for w in worlds]
        first = self.parts[0]
        self.requested_cfg, self.cfg, self.dt, self.device, self.bodies = cfg, first.cfg, dt, device, bodies
        self.config_notes, self.graph = first.config_notes, first.graph
        self.n_envs, self.n_bodies, self.body_names = len(worlds), len(bodies), first.body_names

    @property
    def worlds(self) -> list[WorldSpec]:
        return [p.worlds[0] for p in self.parts]

    @property
    def particle_counts(self) -> list[int]:
        return [p.particle_counts[0] for p in self.parts]

    @property
    def tick(self) -> int:
        return self.parts[0].tick

    @property
    def rebuilds(self) -> int:
        return sum(p.rebuilds for p in self.parts)

    @property
    def wrench(self) -> np.ndarray:
        return np.concatenate([p.wrench for p in self.parts])

    @property
    def force_norm(self) -> np.ndarray:
        return np.concatenate([p.force_norm for p in self.parts])

    def step(self, links: LinkStates, inv_inertia_world: np.ndarray | None = None,
             collider_mass: np.ndarray | None = None) -> np.ndarray:
        N, B = self.n_envs, self.n_bodies
        inv = None if inv_inertia_world is None else np.broadcast_to(inv_inertia_world, (N, B, 3, 3))
        mass = None if collider_mass is None else np.broadcast_to(collider_mass, (N, B))  # (B,) or (N, B), as MPMSoil
        out = []
        for e, p in enumerate(self.parts):
            mine = LinkStates(links.pos[e:e + 1], links.quat[e:e + 1], links.com_vel[e:e + 1], links.ang_vel[e:e + 1])
            out.append(p.step(mine, None if inv is None else inv[e:e + 1], None if mass is None else mass[e:e + 1]))
        return np.concatenate(out)

    def contact_force(self) -> np.ndarray:
        return self.force_norm

    def reset(self, env_ids) -> None:
        for e in np.atleast_1d(env_ids):
            self.parts[int(e)].reset([0])

    def retile(self, i: int, spec: WorldSpec) -> None:
        self.parts[i].retile(0, spec)

    def world_digest(self, env: int) -> str:
        return self.parts[env].world_digest(0)

    def world_digests(self, envs) -> list[str]:
        return [self.parts[e].world_digest(0) for e in envs]

    def surface_window(self, i: int, lo_xy: np.ndarray, n: int, cell: float) -> np.ndarray:
        return self.parts[i].surface_window(0, lo_xy, n, cell)

    def particles_finite(self) -> bool:
        return all(p.particles_finite() for p in self.parts)

    def world_inverse_inertia(self, quat_wxyz: np.ndarray) -> np.ndarray:
        return self.parts[0].world_inverse_inertia(quat_wxyz)

    def describe(self) -> dict:
        parts = [p.describe() for p in self.parts]
        materials: dict[str, dict] = {}
        for d in parts:  # each world's read-back; the same material reads the same in every world
            for name, entry in d["materials"].items():
                if name in materials:
                    materials[name]["particles"] += entry["particles"]
                else:
                    materials[name] = dict(entry)
        return {**parts[0], "solve": "per-world", "worlds": self.n_envs, "particles_per_world": self.particle_counts,
                "model_rebuilds": self.rebuilds, "materials": materials}

    def snapshot(self) -> dict:
        return {"parts": [p.snapshot() for p in self.parts]}

    def restore(self, snap: dict) -> None:
        if "parts" not in snap or len(snap["parts"]) != len(self.parts):
            raise ValueError("MPM resume point: not from a per-world solve of as many worlds")
        for p, part in zip(self.parts, snap["parts"]):
            p.restore(part)


def make_mpm_soil(worlds: list[WorldSpec], bodies: list[ColliderBody], cfg: MPMConfig = MPMConfig(),
                  dt: float = 0.005, device: str = "cpu"):
    """The MPM backend ``cfg.solve`` names: one joint solve (MPMSoil) or one solver per world (PerWorldMPMSoil)."""
    cls = PerWorldMPMSoil if cfg.solve == "per-world" else MPMSoil
    return cls(worlds, bodies, cfg, dt=dt, device=device)


def _layout(w: WorldSpec) -> tuple:
    """What a world's particles and colliders are made from, its tile's position aside."""
    return tuple(w.strips), tuple(w.rocks), w.bed, tuple(w.patch_x), tuple(w.patch_y)


def _body_inverse_inertia(body: ColliderBody) -> np.ndarray:
    """Inverse inertia about the COM in body axes (Newton's convention for colliders)."""
    from softtrack.rotations import quat_to_matrix

    R = quat_to_matrix(np.asarray(body.inertia_quat_wxyz, float))
    return R @ np.diag(1.0 / np.asarray(body.inertia, float)) @ R.T


__all__ = ["MPMConfig", "MPMSoil", "PerWorldMPMSoil", "cpu_profile", "make_mpm_soil", "static_boxes"]
