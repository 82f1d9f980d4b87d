"""Soil-host coupling, report section 4.3: impulses -> per-link wrenches, ancestor transfer,
free-velocity correction, finite checks.

Every 5 ms tick the material returns impulses J at points p. F = J / dt and
tau = (p - COM) x F are summed per link; a child link's wrench moves to its host ancestor
with the extra moment arm; the host applies it during the next tick (one-tick explicit
coupling). Before the next material solve the previous force-induced velocity increment is
removed using the isolated link mass and inertia (the report's approximation); the
articulated effective mass from MuJoCo's inverse inertia is offered as an option. The mass
given to the material solver and the one used in this correction must be the same number.
"""

from __future__ import annotations

import numpy as np

from softtrack.soil.backend import ColliderBody, ColliderShape, LinkStates

# the section 4.3 arithmetic lives beside the backends that use it; re-exported for the coupling's users
from softtrack.soil.wrenches import (
    CouplingError,
)


def articulated_vertical_effective_mass(model, data, body_id: int) -> float:
    """1 / (J_z M^-1 J_z^T) at the body's COM, from MuJoCo's mass matrix (no contacts, no drives)."""
    import mujoco

    jacp = np.zeros((3, model.nv))
    mujoco.mj_jacBodyCom(model, data, jacp, None, body_id)
    jz = jacp[2:3].T.copy()
    x = np.zeros_like(jz)
    mujoco.mj_solveM(model, data, x.T, jz.T)
    return float(1.0 / (jacp[2] @ x[:, 0]))


FOOT_LINK_PATTERN = "ankle"  # soil contact metric: foot/ankle links
SOIL_CONTACT_THRESHOLD_N = 5.0


def collider_bodies_from_mujoco(model, body_names=None):
    """ColliderBody records for every host link with collision geometry (or the named ones)."""
    import mujoco

    kinds = {mujoco.mjtGeom.mjGEOM_CAPSULE: "capsule", mujoco.mjtGeom.mjGEOM_SPHERE: "sphere",
             mujoco.mjtGeom.mjGEOM_BOX: "box"}
    shapes: dict[int, list] = {}
    for g in range(model.ngeom):
        b = int(model.geom_bodyid[g])
        if b == 0 or not (model.geom_contype[g] or model.geom_conaffinity[g]):
            continue
        kind = kinds.get(int(model.geom_type[g]))
        if kind is None:
            continue
        size = model.geom_size[g]
        sz = {"capsule": (float(size[0]), float(size[1])), "sphere": (float(size[0]),),
              "box": tuple(float(x) for x in size)}[kind]
        shapes.setdefault(b, []).append(ColliderShape(kind, tuple(model.geom_pos[g]), tuple(model.geom_quat[g]), sz))
    out = []
    for b in sorted(shapes):
        name = model.body(b).name
        if body_names is not None and name not in body_names:
            continue
        out.append(ColliderBody(name, tuple(shapes[b]), float(model.body_mass[b]), tuple(model.body_ipos[b]),
                                tuple(model.body_inertia[b]), tuple(model.body_iquat[b])))
    return out


class HostSoilCoupling:
    """Runs the report's one-tick explicit scheme between a MuJoCo host and a soil backend.

    After every host tick (positions and velocities of the new state are ready), the link
    states of the soil environments go to the material, which steps once; the returned
    wrenches are queued on the host for the next tick. Soil contact time is accumulated at
    the tick rate (material force > 5 N on a foot/ankle link).
    """

    def __init__(self, host, soil, soil_envs: list[int], bodies, collider_mass: str = "isolated",
                 record: bool = False):
        self.host, self.soil, self.soil_envs = host, soil, list(soil_envs)
        self.corridor_m = 0.0  # MPM corridor half-width around the placed path (soil/setup.move_to_tile); 0: off
        self.bodies = bodies
        self.names = [b.name for b in bodies]
        self.body_ids = np.array([host.body_id(n) for n in self.names])
        self.foot = np.array([FOOT_LINK_PATTERN in n for n in self.names])
        self._soil_rows = np.array(self.soil_envs, dtype=np.int64)[:, None]  # fancy-index helpers
        self._cols = self.body_ids[None, :]
        self.collider_mass = collider_mass
        self.contact_ticks = np.zeros(host.n_envs, dtype=np.int64)
        self.material_force = np.zeros((host.n_envs, host.model.nbody))  # per host body, last tick
        self.material_peak = np.zeros((host.n_envs, host.model.nbody))  # per host body, max since clear_peak()
        self.tick = 0
        self.isolation_checks = 0  # selective resets whose untouched worlds were hashed before and after
        self.isolation_worlds_compared = 0
        self._digests: dict[int, str] = {}  # world digests valid until the next material step
        self.record = record
        self.trace: dict[str, list] = {"t": [], "foot_force_n": [], "sole_z_m": []}
        # soils stepped with the same link states after the material (their wrenches are not applied),
        # moved and reset with it: the planner's model soil beside a soil it cannot clone (planner/trials.py)
        self.followers: list = []
        self.last_wrench: np.ndarray | None = None
        import mujoco

        m = host.model
        self._foot_geoms = {side: [g for g in range(m.ngeom) if (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "")
                                   .startswith(f"{side}_foot")] for side in ("left", "right")}
        self._foot_bodies = [self.names.index(f"{side}_ankle_roll_link") for side in ("left", "right")
                             if f"{side}_ankle_roll_link" in self.names]

    def link_states(self):
        import mujoco

        h = self.host
        n, B = len(self.soil_envs), len(self.body_ids)
        pos, quat = np.zeros((n, B, 3)), np.zeros((n, B, 4))
        lin, ang = np.zeros((n, B, 3)), np.zeros((n, B, 3))
        v6 = np.zeros(6)
        needs_velocity = getattr(self.soil, "needs_velocity", True)
        for i, e in enumerate(self.soil_envs):
            m, d = h.models[e], h.datas[e]
            pos[i], quat[i] = d.xpos[self.body_ids], d.xquat[self.body_ids]
            if not needs_velocity:
                continue
            for k, b in enumerate(self.body_ids):
                mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, b, v6, 0)  # at the COM, world axes
                ang[i, k], lin[i, k] = v6[:3], v6[3:]
        return LinkStates(pos=pos, quat=quat, com_vel=lin, ang_vel=ang)

    def effective_masses(self) -> np.ndarray:
        h = self.host
        return np.array([[articulated_vertical_effective_mass(h.models[e], h.datas[e], b) for b in self.body_ids]
                         for e in self.soil_envs])

    def __call__(self, host) -> None:
        self._digests.clear()  # the material steps: earlier digests no longer describe it
        links = self.link_states()
        mass = self.effective_masses() if self.collider_mass == "articulated" else None
        try:
            W = self.soil.step(links, collider_mass=mass)
        except CouplingError as err:
            raise CouplingError(f"{err} (host tick {host.ticks})") from err
        F = self.soil.contact_force()  # (n_soil_envs, B): |force| per link of this step (SoilBackend)
        rows = self._soil_rows
        for i, e in enumerate(self.soil_envs):
            host.queue_body_wrenches(e, self.body_ids, W[i])  # W was checked finite by the soil backend
        self.last_wrench = W  # what the material exchanged with each link this tick (followers may read it)
        for f in self.followers:
            f.step(links, collider_mass=mass)
        self.material_force[rows, self._cols] = F
        self.material_peak[rows, self._cols] = np.maximum(self.material_peak[rows, self._cols], F)
        self.contact_ticks[self.soil_envs] += (F[:, self.foot] > SOIL_CONTACT_THRESHOLD_N).any(axis=1)
        self.tick += 1
        if self.record:
            self.trace["t"].append(self.tick * host.dt)
            self.trace["foot_force_n"].append(np.linalg.norm(W[:, self._foot_bodies, :3], axis=-1))
            self.trace["sole_z_m"].append(np.array([[self.sole_height(e, side) for side in ("left", "right")]
                                                    for e in self.soil_envs]))

    def sole_height(self, env: int, side: str) -> float:
        """Lowest point of a foot's capsules (world z), from the host's current kinematics."""
        m, d = self.host.models[env], self.host.datas[env]
        z = np.inf
        for g in self._foot_geoms[side]:
            axis_z = d.geom_xmat[g].reshape(3, 3)[2, 2]
            z = min(z, d.geom_xpos[g][2] - abs(axis_z) * m.geom_size[g][1] - m.geom_size[g][0])
        return float(z)

    def reset(self, env: int, spec=None) -> None:
        """Reset one environment's material world (moving it to the tile ``spec`` first, if given) and
        its coupling state. Material-world isolation is checked here, in every run (report sections 3,
        8, 15): the worlds not reset are hashed before and after, and a changed hash stops the run
        naming the world and the tick."""
        if env in self.soil_envs:
            i = self.soil_envs.index(env)
            others = [k for k in range(len(self.soil_envs)) if k != i]
            # consecutive resets with no material step between them reuse the last "after" digests
            cache = self._digests
            missing = [k for k in others if k not in cache]
            cache.update(zip(missing, self.soil.world_digests(missing) if missing else []))
            before = [cache[k] for k in others]
            if spec is not None:
                self.soil.retile(i, spec)
            self.soil.reset([i])
            for f in self.followers:
                if spec is not None:
                    f.retile(i, spec)
                f.reset([i])
            cache.pop(i, None)
            if others:
                after = self.soil.world_digests(others)
                cache.update(zip(others, after))
                for k, a, b in zip(others, before, after):
                    if a != b:
                        raise CouplingError(f"material world of env {self.soil_envs[k]} changed during the reset of "
                                            f"env {env} at coupling tick {self.tick} (isolation broken)")
                self.isolation_checks += 1
                self.isolation_worlds_compared += len(others)
        self.host._pending[env] = 0.0
        self.host._has_pending[env] = False
        self.material_force[env] = 0.0
        self.material_peak[env] = 0.0

    def snapshot(self) -> dict:
        snap = {"contact_ticks": self.contact_ticks.copy(), "material_force": self.material_force.copy(),
                "material_peak": self.material_peak.copy(), "tick": self.tick,
                "isolation": (self.isolation_checks, self.isolation_worlds_compared)}
        if not hasattr(self.soil, "snapshot"):
            raise NotImplementedError(f"soil backend {self.soil.name!r} cannot snapshot its state for an exact resume")
        snap["soil"] = self.soil.snapshot()
        return snap

    def restore(self, snap: dict) -> None:
        self.contact_ticks[:] = snap["contact_ticks"]
        self.material_force[:] = snap["material_force"]
        self.material_peak[:] = snap["material_peak"]
        self.tick = snap["tick"]
        self.isolation_checks, self.isolation_worlds_compared = snap.get("isolation", (0, 0))
        self._digests.clear()
        self.soil.restore(snap["soil"])


def isolation_receipt(coupling) -> dict:
    """How many selective resets had the untouched material worlds hashed before and after (sections 3, 15)."""
    if coupling is None:
        return {"checks": 0, "worlds_compared": 0, "note": "no material worlds (rigid ground or ground tiles only)"}
    return {"checks": coupling.isolation_checks, "worlds_compared": coupling.isolation_worlds_compared,
            "material_model_rebuilds": getattr(coupling.soil, "rebuilds", 0),
            "note": "a changed world stops the run (CouplingError), so a finished run had none"}


def undesired_contacts(host_force: np.ndarray, material_force: np.ndarray, selected: np.ndarray,
                       threshold: float = SOIL_CONTACT_THRESHOLD_N) -> np.ndarray:
    """Count of selected bodies above the threshold in host contact or material force; a body counts once."""
    over = (host_force > threshold) | (material_force > threshold)
    return (over & selected).sum(axis=-1)
