"""The MuJoCo scene: the G1 MJCF from the holosoma wheel plus the rigid ground.

The MJCF's motors are turned into PD drives that MuJoCo evaluates inside every 5 ms tick
(force = Kp (target - q) - Kd qdot, clipped to the training effort limits): the library
computes the PD law in its C step, so there is no Python work per tick. The XML caps hip
roll at 88 N*m while the teacher trained with 139 (docs/engine-facts.md §2): the force ranges are
set here from ``robot.py``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from softtrack import assets
from softtrack.robot import JOINT_NAMES, Drive, G1Spec, read_spec_from_model

PHYSICS_DT = 0.005  # 200 Hz physics, decimation 4: a 50 Hz policy (docs/engine-facts.md §3)
DECIMATION = 4  # 50 Hz policy
RIGID_FRICTION = (0.8, 0.005, 0.0001)  # report section 4.1, nominal MuJoCo rigid geometry


@dataclass(frozen=True)
class SceneConfig:
    """Host scene settings (every field ends up in the run's config.json)."""
    physics_dt: float = PHYSICS_DT
    """Host physics tick in seconds."""
    integrator: str = "implicitfast"
    """MuJoCo integrator; implicitfast treats the PD damping implicitly, like PhysX drives."""
    joint_frictionloss: float = 0.0
    """The MJCF sets 0.1; the teacher trained with zero joint friction (its config), so 0."""
    ground: bool = True
    """Add the infinite rigid floor at z = 0 (named `floor`, which the MJCF's foot pairs need)."""
    terrain_slots: int = 0
    """Box slots for a tile's rigid parts (aprons, bed, ground strips, rocks); with slots the
    infinite floor drops to the box bottom (-0.20 m) and the slots carry the tile."""
    visual_meshes: bool = False
    """Keep the MJCF's visual meshes (contype = conaffinity = 0). Only a renderer needs them; the
    physics never reads them (every body's inertia is given in the MJCF), yet they are 99.9 % of
    the compiled model: 71 MB and a 0.8 s compile with them, 0.09 MB and 1 ms without."""
    drive: Drive | None = None
    """The teacher's own PD gains, action scale and default pose (policy.teachers); None: the report's
    section 5.1 drive, which the holosoma teachers match."""


def build_spec(cfg: SceneConfig, mjcf: Path | None = None) -> mujoco.MjSpec:
    mjcf = mjcf or assets.asset_path(assets.G1_MJCF)
    spec = mujoco.MjSpec.from_file(str(mjcf))
    spec.option.timestep = cfg.physics_dt
    spec.option.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{cfg.integrator.upper()}")
    if not cfg.visual_meshes:
        drop_visual_meshes(spec)
    if cfg.ground:
        floor = spec.worldbody.add_geom()
        floor.name = "floor"
        floor.type = mujoco.mjtGeom.mjGEOM_PLANE
        floor.size = [0.0, 0.0, 0.05]
        floor.friction = list(RIGID_FRICTION)
        if cfg.terrain_slots:
            from softtrack.terrain.geometry import BOX_BOTTOM_Z

            floor.pos = [0.0, 0.0, BOX_BOTTOM_Z]
    else:
        # the MJCF's foot/floor contact pairs name a floor; without one they must go
        for pair in list(spec.pairs):
            spec.delete(pair)
    for k in range(cfg.terrain_slots):
        g = spec.worldbody.add_geom()
        g.name = f"terrain_slot_{k}"
        g.type = mujoco.mjtGeom.mjGEOM_BOX
        g.size = [0.01, 0.01, 0.01]
        g.pos = [0.0, 0.0, -100.0 - k]
        g.friction = list(RIGID_FRICTION)
        g.contype, g.conaffinity = 0, 0
    if cfg.terrain_slots:
        # the foot/floor pairs (friction 0.8) do not cover the slots; MuJoCo combines friction by
        # the maximum, so the sole capsules carry the rigid friction 0.8 themselves
        for g in spec.geoms:
            if g.name and g.name.endswith("_collision") and "_foot" in g.name:
                g.friction = list(RIGID_FRICTION)
    return spec


def drop_visual_meshes(spec: mujoco.MjSpec) -> None:
    """Delete the mesh geoms that take part in no collision, then the meshes nothing uses.
    Refused if a body would lose the geometry its inertia comes from."""
    for body in spec.bodies:
        if body.name != "world" and not body.explicitinertial:
            raise ValueError(f"body {body.name} takes its inertia from its geoms; keep the visual meshes")
    for g in list(spec.geoms):
        if g.type == mujoco.mjtGeom.mjGEOM_MESH and g.contype == 0 and g.conaffinity == 0:
            spec.delete(g)
    used = {g.meshname for g in spec.geoms if g.type == mujoco.mjtGeom.mjGEOM_MESH}
    for mesh in list(spec.meshes):
        if mesh.name not in used:
            spec.delete(mesh)


def configure_drives(model: mujoco.MjModel, robot: G1Spec) -> None:
    """Turn every motor into a PD position drive with the robot's gains and effort limits."""
    for i, name in enumerate(JOINT_NAMES):
        a = model.actuator(name).id
        j = model.joint(name).id
        if model.actuator_trnid[a, 0] != j:
            raise ValueError(f"actuator {name} does not drive joint {name}")
        kp, kd, effort = robot.kp[i], robot.kd[i], robot.effort_limit[i]
        model.actuator_gaintype[a] = mujoco.mjtGain.mjGAIN_FIXED
        model.actuator_gainprm[a, :] = 0.0
        model.actuator_gainprm[a, 0] = kp
        model.actuator_biastype[a] = mujoco.mjtBias.mjBIAS_AFFINE
        model.actuator_biasprm[a, :] = 0.0
        model.actuator_biasprm[a, 1] = -kp
        model.actuator_biasprm[a, 2] = -kd
        model.actuator_ctrllimited[a] = 0
        model.actuator_forcelimited[a] = 1
        model.actuator_forcerange[a] = (-effort, effort)


def place_terrain_slots(spec: mujoco.MjSpec, boxes) -> None:
    """Put a tile's rigid boxes into the spec's slots before compiling (unused slots disabled, far
    below), so that MuJoCo's bounding-volume hierarchy and midphase culling see the real boxes."""
    slots = [g for g in spec.geoms if (g.name or "").startswith("terrain_slot_")]
    if len(boxes) > len(slots):
        raise ValueError(f"{len(boxes)} rigid boxes but only {len(slots)} terrain slots")
    for k, g in enumerate(slots):
        if k < len(boxes):
            g.pos, g.size = list(boxes[k].centre), list(boxes[k].half)
            g.contype, g.conaffinity = 1, 1
        else:
            g.pos, g.size = [0.0, 0.0, -100.0 - k], [0.01, 0.01, 0.01]
            g.contype, g.conaffinity = 0, 0
        g.quat = [1.0, 0.0, 0.0, 0.0]


def build_model(cfg: SceneConfig = SceneConfig(), mjcf: Path | None = None, boxes=None,
                spec: mujoco.MjSpec | None = None) -> tuple[mujoco.MjModel, G1Spec]:
    """Compile the scene; ``boxes`` fill the terrain slots first. Pass the same ``spec`` for many
    tiles: MuJoCo then reuses its processed meshes (a recompile takes ~0.1 s instead of ~0.6 s)."""
    spec = spec or build_spec(cfg, mjcf)
    if boxes is not None:
        place_terrain_slots(spec, boxes)
    model = spec.compile()
    robot = read_spec_from_model(model, cfg.drive)
    configure_drives(model, robot)
    model.dof_frictionloss[:] = np.where(np.arange(model.nv) >= 6, cfg.joint_frictionloss, 0.0)
    return model, robot
