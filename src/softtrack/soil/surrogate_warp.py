"""The surrogate's per-tick step as one Warp kernel (float64), the same model as the NumPy path.

Why: for one environment the NumPy step is ~150 small array operations (~0.4 ms per tick), far
more than MuJoCo's own tick; four kernel launches on preallocated arrays cost a fraction of
that, and the same kernel runs batched on a GPU. The model, the order of operations and the
heightfield update follow `SurrogateSoil.point_forces` / `_deform` line by line (a parity test
compares the two paths); see surrogate.py for the physics and its sources.

One kernel, one thread per environment, four passes over its sample points: (1) points,
velocities, pressures, shear, lateral, viscous and suction forces, plastic targets; (2) the
surface lowered to the plastic targets; (3) per-link wrenches and each flowed point's displaced
volume; (4) the piled share on the 4 neighbours. One launch per tick, because on a CPU the
launch, not the arithmetic, is the cost; environments stay parallel on a GPU. Each thread sums
its own environment in point order, so results do not depend on the batch.
"""

from __future__ import annotations

import numpy as np

from softtrack.soil.warp_runtime import init_warp

wp = init_warp()

# column order of the parameter table = SurrogateMaterial's field order (checked at build)
PARAMS = ("density", "k_c", "k_phi", "n", "k_unload", "cohesion", "friction_angle", "shear_K", "alpha_lateral",
          "yield_stress", "viscosity", "viscous_length", "suction", "relax_K",
          "floor_length")
GRAVITY = wp.constant(wp.float64(9.81))
FLOOR_GAP_MIN = wp.constant(wp.float64(0.001))  # surrogate.FLOOR_GAP_MIN


@wp.func
def rotate(q: wp.vec4d, v: wp.vec3d):
    """Rotate v by the unit quaternion q = (w, x, y, z)."""
    u = wp.vec3d(q[1], q[2], q[3])
    t = wp.float64(2.0) * wp.cross(u, v)
    return v + q[0] * t + wp.cross(u, t)


@wp.func
def points_one(e: wp.int32, p: wp.int32, pos: wp.array2d(dtype=wp.vec3d), quat: wp.array2d(dtype=wp.vec4d), offset: wp.array(dtype=wp.vec3d),  # noqa: E501  (a Warp function's typed signature)
                  local_pts: wp.array(dtype=wp.vec3d), owner: wp.array(dtype=wp.int32),
                  radii: wp.array(dtype=wp.float64), lengths: wp.array(dtype=wp.float64),
                  mat: wp.array3d(dtype=wp.int32), height: wp.array3d(dtype=wp.float64),
                  surface0: wp.array3d(dtype=wp.float64), bed: wp.array(dtype=wp.float64),
                  prm: wp.array2d(dtype=wp.float64), fresh: wp.array(dtype=wp.int32),
                  prev: wp.array2d(dtype=wp.vec3d), shear_j: wp.array2d(dtype=wp.float64),
                  elastic: wp.array2d(dtype=wp.float64),
                  x0: wp.float64, y0: wp.float64, cell: wp.float64, nx: wp.int32, ny: wp.int32, dt: wp.float64,
                  pts: wp.array2d(dtype=wp.vec3d), force: wp.array2d(dtype=wp.vec3d), ci: wp.array2d(dtype=wp.int32),
                  cj: wp.array2d(dtype=wp.int32), flow: wp.array2d(dtype=wp.int32),
                  target: wp.array2d(dtype=wp.float64), before: wp.array2d(dtype=wp.float64)):
    zero = wp.float64(0.0)
    tiny = wp.float64(1e-9)
    b = owner[p]
    pt = pos[e, b] - offset[e] + rotate(quat[e, b], local_pts[p])
    vel = wp.vec3d(zero, zero, zero)
    if fresh[e] == 0:
        vel = (pt - prev[e, p]) / dt
    prev[e, p] = pt
    pts[e, p] = pt
    ix = wp.int32(wp.floor((pt[0] - x0) / cell))
    iy = wp.int32(wp.floor((pt[1] - y0) / cell))
    inside = ix >= 0 and ix < nx and iy >= 0 and iy < ny
    ixc = wp.min(wp.max(ix, 0), nx - 1)
    iyc = wp.min(wp.max(iy, 0), ny - 1)
    m = wp.int32(0)
    if inside:
        m = mat[e, ixc, iyc]
    surf = height[e, ixc, iyc]
    r = radii[p]
    bottom = pt[2] - r
    delta = surf - bottom
    contact = m > 0 and delta > zero
    density = prm[m, 0]
    k_c = prm[m, 1]
    k_phi = prm[m, 2]
    n_exp = prm[m, 3]
    k_unload = prm[m, 4]
    cohesion = prm[m, 5]
    phi = prm[m, 6]
    shear_K = prm[m, 7]
    alpha = prm[m, 8]
    tau_y = prm[m, 9]
    eta = prm[m, 10]
    h_v = prm[m, 11]
    suction = prm[m, 12]
    width = wp.float64(2.0) * r
    area = width * lengths[p]
    sink = wp.max(surface0[e, ixc, iyc] - bottom, zero)
    p_yield = (k_c / width + k_phi) * wp.pow(sink, n_exp)
    p_yield = p_yield * (wp.float64(1.0) + prm[m, 14] / wp.max(bottom - bed[e], FLOOR_GAP_MIN))  # finite layer
    speed_h = wp.sqrt(vel[0] * vel[0] + vel[1] * vel[1])
    relax_K = prm[m, 13]
    relaxing = contact and relax_K > zero  # shear relaxation (surrogate.py, point_forces)
    pushed = False
    if relaxing:
        admissible = elastic[e, p] * wp.exp(-speed_h * dt / wp.max(relax_K, tiny)) + wp.max(-vel[2], zero) * dt
        if delta > admissible:
            pushed = True
            delta = admissible
    p_el = k_unload * wp.max(delta, zero)
    press = zero
    if contact:
        press = wp.min(p_el, p_yield)
    flowed = contact and p_el > p_yield
    new_surf = surf
    if flowed:
        new_surf = bottom + p_yield / wp.max(k_unload, tiny)
    elif pushed:
        new_surf = bottom + delta
    if pushed:
        flowed = True
    new_surf = wp.max(new_surf, bed[e])
    el = zero
    if relaxing:
        el = wp.max(new_surf - bottom, zero)
    elastic[e, p] = el
    ci[e, p] = ixc
    cj[e, p] = iyc
    flow[e, p] = wp.int32(0)
    if flowed:
        flow[e, p] = wp.int32(1)
    target[e, p] = new_surf
    before[e, p] = surf
    fz = press * area
    immersed = m > 0 and sink > zero
    depth = zero
    if immersed:
        depth = sink
    dx = zero
    dy = zero
    if speed_h > tiny:
        dx = vel[0] / speed_h
        dy = vel[1] / speed_h
    sj = zero
    if contact:
        sj = shear_j[e, p] + speed_h * dt
    shear_j[e, p] = sj
    shear = (cohesion + press * wp.tan(phi)) * (wp.float64(1.0) - wp.exp(-sj / wp.max(shear_K, tiny))) * area
    lateral = alpha * density * GRAVITY * depth * wp.min(depth, wp.float64(2.0) * r) * lengths[p]
    hmag = zero
    if contact:
        hmag = shear
    if speed_h > tiny:
        hmag = hmag + lateral
    speed = wp.length(vel)
    visc = zero
    if immersed:
        visc = (tau_y * wp.tanh(speed / wp.float64(0.01)) + eta * speed / h_v) * area
    vdir = wp.vec3d(zero, zero, zero)
    if speed > tiny:
        vdir = vel / speed
    f = wp.vec3d(-dx * hmag, -dy * hmag, fz) - vdir * visc
    if immersed and vel[2] > zero:
        f = wp.vec3d(f[0], f[1], f[2] - suction * area)
    force[e, p] = f


@wp.func
def lower_one(e: wp.int32, p: wp.int32, flow: wp.array2d(dtype=wp.int32), ci: wp.array2d(dtype=wp.int32), cj: wp.array2d(dtype=wp.int32),  # noqa: E501  (a Warp function's typed signature)
                 target: wp.array2d(dtype=wp.float64), height: wp.array3d(dtype=wp.float64)):
    if flow[e, p] == 1:
        wp.atomic_min(height, e, ci[e, p], cj[e, p], target[e, p])


@wp.func
def wrench_one(e: wp.int32, p: wp.int32, pos: wp.array2d(dtype=wp.vec3d), quat: wp.array2d(dtype=wp.vec4d), offset: wp.array(dtype=wp.vec3d),  # noqa: E501  (a Warp function's typed signature)
                  com_local: wp.array(dtype=wp.vec3d), owner: wp.array(dtype=wp.int32), pts: wp.array2d(dtype=wp.vec3d),
                  force: wp.array2d(dtype=wp.vec3d), dt: wp.float64,
                  flow: wp.array2d(dtype=wp.int32), ci: wp.array2d(dtype=wp.int32), cj: wp.array2d(dtype=wp.int32),
                  before: wp.array2d(dtype=wp.float64), height: wp.array3d(dtype=wp.float64),
                  pile: wp.float64, w_force: wp.array2d(dtype=wp.vec3d), w_torque: wp.array2d(dtype=wp.vec3d),
                  share: wp.array2d(dtype=wp.float64)):
    b = owner[p]
    com = pos[e, b] - offset[e] + rotate(quat[e, b], com_local[b])
    f = (force[e, p] * dt) / dt  # impulse J = F dt back to F = J / dt, as coupling.impulses_to_wrenches
    wp.atomic_add(w_force, e, b, f)
    wp.atomic_add(w_torque, e, b, wp.cross(pts[e, p] - com, f))
    s = wp.float64(0.0)
    if flow[e, p] == 1:
        s = pile * wp.max(before[e, p] - height[e, ci[e, p], cj[e, p]], wp.float64(0.0)) / wp.float64(4.0)
    share[e, p] = s


@wp.func
def pile_one(e: wp.int32, p: wp.int32, flow: wp.array2d(dtype=wp.int32), ci: wp.array2d(dtype=wp.int32), cj: wp.array2d(dtype=wp.int32),  # noqa: E501  (a Warp function's typed signature)
                share: wp.array2d(dtype=wp.float64), nx: wp.int32, ny: wp.int32, height: wp.array3d(dtype=wp.float64)):
    if flow[e, p] == 1:
        i = ci[e, p]
        j = cj[e, p]
        s = share[e, p]
        wp.atomic_add(height, e, wp.min(i + 1, nx - 1), j, s)
        wp.atomic_add(height, e, wp.max(i - 1, 0), j, s)
        wp.atomic_add(height, e, i, wp.min(j + 1, ny - 1), s)
        wp.atomic_add(height, e, i, wp.max(j - 1, 0), s)


@wp.kernel
def step_kernel(pos: wp.array2d(dtype=wp.vec3d), quat: wp.array2d(dtype=wp.vec4d), offset: wp.array(dtype=wp.vec3d),
                local_pts: wp.array(dtype=wp.vec3d), owner: wp.array(dtype=wp.int32),
                radii: wp.array(dtype=wp.float64), lengths: wp.array(dtype=wp.float64),
                mat: wp.array3d(dtype=wp.int32), height: wp.array3d(dtype=wp.float64),
                surface0: wp.array3d(dtype=wp.float64), bed: wp.array(dtype=wp.float64),
                prm: wp.array2d(dtype=wp.float64), fresh: wp.array(dtype=wp.int32),
                prev: wp.array2d(dtype=wp.vec3d), shear_j: wp.array2d(dtype=wp.float64),
                elastic: wp.array2d(dtype=wp.float64),
                x0: wp.float64, y0: wp.float64, cell: wp.float64, nx: wp.int32, ny: wp.int32, dt: wp.float64,
                pts: wp.array2d(dtype=wp.vec3d), force: wp.array2d(dtype=wp.vec3d), ci: wp.array2d(dtype=wp.int32),
                cj: wp.array2d(dtype=wp.int32), flow: wp.array2d(dtype=wp.int32),
                target: wp.array2d(dtype=wp.float64), before: wp.array2d(dtype=wp.float64),
                com_local: wp.array(dtype=wp.vec3d), pile: wp.float64, w_force: wp.array2d(dtype=wp.vec3d),
                w_torque: wp.array2d(dtype=wp.vec3d), share: wp.array2d(dtype=wp.float64), n_points: wp.int32):
    """One environment per thread; its points in four passes, in the NumPy path's order: every point
    reads the surface before any of this tick's deformation, all lowering precedes the volume
    bookkeeping, which precedes the piling."""
    e = wp.tid()
    for p in range(n_points):
        points_one(e, p, pos, quat, offset, local_pts, owner, radii, lengths, mat, height, surface0, bed, prm, fresh,
                   prev, shear_j, elastic, x0, y0, cell, nx, ny, dt, pts, force, ci, cj, flow, target, before)
    for p in range(n_points):
        lower_one(e, p, flow, ci, cj, target, height)
    for p in range(n_points):
        wrench_one(e, p, pos, quat, offset, com_local, owner, pts, force, dt, flow, ci, cj, before, height, pile,
                   w_force, w_torque, share)
    for p in range(n_points):
        pile_one(e, p, flow, ci, cj, share, nx, ny, height)


class WarpStep:
    """Preallocated device arrays of one SurrogateSoil; the soil's NumPy state arrays become views of them."""

    def __init__(self, soil, device: str = "cpu"):
        self.soil, self.device = soil, device
        N, B, P = soil.n_envs, soil.n_bodies, len(soil.owner)
        arr = lambda a, dt: wp.array(np.ascontiguousarray(a), dtype=dt, device=device)  # noqa: E731
        self.pos = wp.zeros((N, B), dtype=wp.vec3d, device=device)
        self.quat = wp.zeros((N, B), dtype=wp.vec4d, device=device)
        self.offset = arr(soil.offset, wp.vec3d)
        self.local_pts = arr(soil.local_pts, wp.vec3d)
        self.owner = arr(soil.owner.astype(np.int32), wp.int32)
        self.radii = arr(soil.radii, wp.float64)
        self.lengths = arr(soil.lengths, wp.float64)
        self.mat = arr(soil.mat.astype(np.int32), wp.int32)
        self.height = arr(soil.height, wp.float64)
        self.surface0 = arr(soil.surface0, wp.float64)
        self.bed = arr(soil.bed, wp.float64)
        self.com_local = arr(np.array([b.com for b in soil.bodies], float).reshape(B, 3), wp.vec3d)
        self.fresh = wp.zeros(N, dtype=wp.int32, device=device)
        self.prev = wp.zeros((N, P), dtype=wp.vec3d, device=device)
        self.shear_j = arr(soil.shear_j, wp.float64)
        self.elastic = arr(soil.elastic, wp.float64)
        for name in ("pts", "force"):
            setattr(self, name, wp.zeros((N, P), dtype=wp.vec3d, device=device))
        for name in ("ci", "cj", "flow"):
            setattr(self, name, wp.zeros((N, P), dtype=wp.int32, device=device))
        for name in ("target", "before", "share"):
            setattr(self, name, wp.zeros((N, P), dtype=wp.float64, device=device))
        self.w_force = wp.zeros((N, B), dtype=wp.vec3d, device=device)
        self.w_torque = wp.zeros((N, B), dtype=wp.vec3d, device=device)
        self.set_parameters(soil._param_rows)
        # the soil's state arrays are views of these (CPU): reset, snapshots and digests keep working
        soil.height = self.height.numpy()
        soil.shear_j = self.shear_j.numpy()
        soil.elastic = self.elastic.numpy()
        soil.prev_points = self.prev.numpy()
        self._pos, self._quat = self.pos.numpy(), self.quat.numpy()
        self._fresh, self._pts = self.fresh.numpy(), self.pts.numpy()
        self._wf, self._wt = self.w_force.numpy(), self.w_torque.numpy()

    _fast = None
    prm = None

    def update_worlds(self) -> None:
        """Copy the soil's per-world geometry (tile offset, material map, bed) to the device after a move
        to another tile."""
        soil = self.soil
        self.offset.assign(np.ascontiguousarray(soil.offset))
        self.mat.assign(np.ascontiguousarray(soil.mat.astype(np.int32)))
        self.bed.assign(np.ascontiguousarray(soil.bed))

    def set_parameters(self, rows: np.ndarray) -> None:
        rows = np.ascontiguousarray(rows, dtype=np.float64)
        if getattr(self, "prm", None) is not None and tuple(self.prm.shape) == rows.shape:
            self.prm.assign(rows)  # in place: the recorded launch keeps pointing at this buffer
            return
        self.prm = wp.array(np.ascontiguousarray(rows, dtype=np.float64), dtype=wp.float64, device=self.device)
        self._launches = None  # recorded again with the new table

    def _record(self) -> list:
        """The fused launch with its arguments packed once (every input is a fixed buffer)."""
        s = self.soil
        c = s.cfg
        return [wp.launch(step_kernel, dim=s.n_envs, device=self.device, record_cmd=True, inputs=[
            self.pos, self.quat, self.offset, self.local_pts, self.owner, self.radii, self.lengths, self.mat,
            self.height, self.surface0, self.bed, self.prm, self.fresh, self.prev, self.shear_j, self.elastic,
            float(s.x0), float(s.y0), float(c.cell), int(s.nx), int(s.ny), float(s.dt),
            self.pts, self.force, self.ci, self.cj, self.flow, self.target, self.before,
            self.com_local, float(c.pile_fraction), self.w_force, self.w_torque, self.share, len(s.owner)])]

    def step(self, pos: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Wrenches (N, B, 6) and the sample points (N, P, 3) for link poses in world coordinates."""
        s = self.soil
        self._pos[:] = pos
        self._quat[:] = quat
        self._fresh[:] = s.fresh
        self._wf[:] = 0.0
        self._wt[:] = 0.0
        if self._launches is None:
            self._launches = self._record()
            self._fast = None
            for launch in self._launches:
                launch.launch()
            self._fast = _cpu_replay(self._launches)
        elif self._fast is not None:
            for forward, bounds, args in self._fast:
                forward(bounds, args)
        else:
            for launch in self._launches:
                launch.launch()
        return np.concatenate([self._wf, self._wt], axis=-1), self._pts


def _cpu_replay(launches) -> list | None:
    """For recorded CPU launches, the kernel entry point with its argument struct packed once.

    Warp's CPU ``Launch.launch()`` builds a fresh ctypes struct of every argument on each call (36 ``setattr``
    here): measured 2026-12-17, one G1 world's tick takes 99-103 us with it and 63-66 us without, and the
    difference put one environment under half the rigid-ground control rate. Every argument of our launch is a
    fixed buffer or a constant (a new parameter table records the launch again), so one packed struct stays valid.
    This reads Warp internals (its per-kernel invoke cache and hooks, warp 1.x); if any is missing, or on a GPU, it
    returns None and the public replay runs. The Warp-vs-NumPy parity tests run through this path."""
    import ctypes

    out = []
    for launch in launches:
        try:
            if not launch.device.is_cpu or launch.adjoint:
                return None
            params = launch.params
            key = (tuple(type(p) for p in params[1:]), False)
            ArgsStruct, fields = launch.kernel._invoke_cache[key]
            args = ArgsStruct()
            for i, (name, _) in enumerate(fields):
                setattr(args, name, params[1 + i])
            out.append((launch.hooks.forward, ctypes.byref(params[0]), ctypes.byref(args), args))
        except (AttributeError, KeyError, TypeError, ValueError):
            return None
    return [(f, b, a) for f, b, a, _keep in out] if out else None
