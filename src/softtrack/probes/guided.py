"""A rotation-locked body on a vertical (and optional sideways) guide over a small MPM bed.

Shared by the guided-foot and force-depth probes: the seven G1 left-foot capsules (read
from the MJCF), a guide actuator with a force cap, gravity, and the material force from
the same MPM backend and coupling the robot uses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from softtrack.soil.backend import ColliderBody, LinkStates, WorldSpec
from softtrack.soil.mpm import MPMConfig, MPMSoil
from softtrack.terrain.geometry import Strip, bed_for_depth

GRAVITY = 9.81
BED_X = (-0.21, 0.29)  # the default 0.5 x 0.4 m bed under the G1 sole (docs/engine-facts.md §5)
BED_Y = (-0.20, 0.20)
LOCKED_INERTIA = 1.0e8  # rotation constrained, as the report's probe


@dataclass(frozen=True)
class ProbeBed:
    """The material bed under a probe's sole (m, in the sole's frame; the sole starts over x = y = 0).

    The walls sit at the bed's edges; a bed sized to the probe keeps the particle count (and so a
    fine voxel) affordable. Widen it to check that the walls do not change the answer."""
    x: tuple[float, float] = BED_X
    """Bed extent along x (the drag direction), m."""
    y: tuple[float, float] = BED_Y
    """Bed extent along y, m."""

    def check(self) -> None:
        from softtrack.errors import InputError

        for name, (lo, hi) in (("--bed.x", self.x), ("--bed.y", self.y)):
            if not (lo < 0 < hi):
                raise InputError(f"{name} {lo} {hi}: the bed must extend on both sides of the sole (lo < 0 < hi)")


def left_foot_shapes():
    from softtrack.host.scene import build_model
    from softtrack.soil.coupling import collider_bodies_from_mujoco

    model, _ = build_model()
    (foot,) = collider_bodies_from_mujoco(model, ["left_ankle_roll_link"])
    sole = min(s.pos[2] - s.size[0] for s in foot.shapes)  # lowest capsule point in the link frame
    return foot.shapes, sole


def guided_soil(material: str, depth: float, cfg: MPMConfig, mass: float, shapes,
                bed: ProbeBed = ProbeBed(), device: str = "cpu") -> MPMSoil:
    world = WorldSpec(origin_xy=np.zeros(2), strips=(Strip(material, *bed.x),), rocks=(), bed=bed_for_depth(depth),
                      patch_x=bed.x, patch_y=bed.y)
    body = ColliderBody("guided_foot", shapes, mass, (0.0, 0.0, 0.0), (LOCKED_INERTIA,) * 3, (1.0, 0.0, 0.0, 0.0))
    return MPMSoil([world], [body], cfg, device=device)


@dataclass
class GuidedState:
    pos: np.ndarray  # body frame origin (3,)
    vel: np.ndarray  # (3,)


def material_step(soil: MPMSoil, st: GuidedState) -> np.ndarray:
    links = LinkStates(pos=st.pos[None, None], quat=np.array([[[1.0, 0.0, 0.0, 0.0]]]),
                       com_vel=st.vel[None, None], ang_vel=np.zeros((1, 1, 3)))
    return soil.step(links)[0, 0, :3]


def run_material_depth_cases(cfg, probe: str, run_case, figure, progress=None) -> dict:
    """Run a probe for every material and depth of cfg into cfg.out: JSON, figure and receipt."""
    from softtrack.provenance import RunDir, write_json

    stem = probe.replace("-", "_")
    from softtrack.soil.config import check_device

    cfg.bed.check()  # before the run directory exists
    check_device(cfg.device)
    run = RunDir(cfg.out, f"probe {probe}", cfg)
    cases = []
    try:
        for m in cfg.materials:
            for d in cfg.depths:
                cases.append(run_case(cfg, m, d))
                if progress:
                    progress(m, d, cases[-1])
        result = {"probe": probe, "cases": cases}
        write_json(cfg.out / f"{stem}.json", result)
        figure(cases, cfg.out / f"{stem}.png")
    except BaseException as e:
        run.finish("failed", error=f"{type(e).__name__}: {e}")
        raise
    run.finish("ok", devices={"soil": cfg.device})
    return result
